"""Objective of the dig planners: Eq. 12-17 with the min-max normalisation of Eq. 27 (Table 4).

J1 = t_f (Eq. 12); J2 = |1 - V/V_n| as a fraction (Eq. 13 prints "x 100 %", but Table 4's bounds
0..2 only fit a fraction); J3 = (E_h + E_c) / V in kWh/m^3 (Eq. 14) with the mechanical energies
E_h = int F_h v_r dt and E_c = int F_c r_dot dt (Eq. 15-16); J = w1 J1n + w2 J2n + w3 J3n
(Eq. 17), each J_in = (J_i - J_i,min) / (J_i,max - J_i,min) (Eq. 27).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.dynamics import DigState
from planner.params import Objective

J_PER_KWH = 3.6e6
V_FLOOR_FRACTION = 0.1  # J3 of a near-empty dipper is taken at V = 10 % of V_n (keeps J finite and smooth far from C4)


@dataclass(frozen=True)
class ObjectiveValue:
    J: float
    J1: float  # s
    J2: float  # fraction
    J3: float  # kWh/m^3
    E_h_J: float
    E_c_J: float
    V_m3: float


def energies_J(st: DigState) -> tuple[float, float]:
    """E_h = int F_h v_r dt (Eq. 15) and E_c = int F_c r_dot dt (Eq. 16), trapezoidal rule."""
    half_dt = 0.5 * np.diff(st.t_s)  # the trapezoidal rule as dot products (np.trapezoid's dispatch costs more)
    p_h = st.hoist_force_N * st.rope.speed_m_s
    p_c = st.crowd_force_N * st.joint.r_dot_m_s
    return float(half_dt @ (p_h[1:] + p_h[:-1])), float(half_dt @ (p_c[1:] + p_c[:-1]))


def normalise(value: float, bounds: tuple[float, float]) -> float:
    """Eq. 27: (J - J_min) / (J_max - J_min)."""
    return (value - bounds[0]) / (bounds[1] - bounds[0])


def evaluate_objective(st: DigState, V_n_m3: float, obj: Objective) -> ObjectiveValue:
    """Eq. 12-17 and 27 for one dig."""
    t_f = float(st.t_s[-1])
    V = float(st.volume_m3[-1])
    E_h, E_c = energies_J(st)
    J2 = abs(1.0 - V / V_n_m3)
    J3 = (E_h + E_c) / J_PER_KWH / max(V, V_FLOOR_FRACTION * V_n_m3)
    w1, w2, w3 = obj.weights
    J = (w1 * normalise(t_f, obj.J1_s) + w2 * normalise(J2, obj.J2)
         + w3 * normalise(J3, obj.J3_kWh_m3))
    return ObjectiveValue(J, t_f, J2, J3, E_h, E_c, V)
