"""Constraints C1-C13 (Eq. 19-25) with Table 2's values.

Each constraint compares one quantity of the dig with its limit. For the optimiser every C_i is
scaled by a reference of its own unit (mostly the limit itself), so COBYLA's constraint tolerance
0.01 means 1 % of the limit; `scaled_constraints` returns them in the C_i <= 0 form of Eq. 18.

Forces and powers (C10-C13) are taken in magnitude: the drive must also hold a braking force
(the crowd brakes early in the dig, F_c < 0), and the inverter's torque and power limits apply in
both directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.dynamics import DigState
from planner.export import crowd_speed_rpm
from planner.params import Drive, Limits
from planner.resistance import Section

NAMES = tuple(f"C{i}" for i in range(1, 14))

DESCRIPTION = {
    "C1": "lowest point of the dipper bottom above the ground line (m)",
    "C2": "clearance of the teeth above the pile at t_f (m)",
    "C3": "largest handle extension r_max (m)",
    "C4": "loaded volume V, at least fill_min * V_n (m^3)",
    "C5": "loaded volume V, at most fill_max * V_n (m^3)",
    "C6": "largest rope speed v_r,max (m/s)",
    "C7": "largest handle speed r_dot,max (m/s)",
    "C8": "smallest rope speed v_r,min (m/s)",
    "C9": "smallest crowd motor speed i_c (r_dot / r_p + c_theta theta_dot) (rpm)",
    "C10": "largest hoist force |F_h|max (N)",
    "C11": "largest crowd force |F_c|max (N)",
    "C12": "largest hoist power |P_h|max (W)",
    "C13": "largest crowd power |P_c|max (W)",
}

# +1: quantity <= limit; -1: quantity >= limit
SENSE = np.array([-1, -1, +1, -1, +1, +1, +1, -1, -1, +1, +1, +1, +1], dtype=float)


@dataclass(frozen=True)
class ConstraintSet:
    """Quantities, limits and reference scales of C1-C13 (arrays of 13, in NAMES order)."""

    values: np.ndarray
    limits: np.ndarray
    scales: np.ndarray

    @property
    def scaled(self) -> np.ndarray:
        """C_i / scale_i in the C_i <= 0 form (positive = violated)."""
        return SENSE * (self.values - self.limits) / self.scales

    def violated(self, tolerance: float) -> list[str]:
        # "not <=" so that a NaN quantity (a degenerate dig) counts as violated, never as met
        return [n for n, g in zip(NAMES, self.scaled) if not g <= tolerance]

    def as_dict(self) -> dict[str, tuple[float, float]]:
        return {n: (float(v), float(lim)) for n, v, lim in zip(NAMES, self.values, self.limits)}

    def describe(self, names) -> str:
        return describe_violations(self.as_dict(), names)


def describe_violations(constraints: dict[str, tuple[float, float]], names) -> str:
    """One line per violated constraint for a message: "C4 (meaning): value violates >= limit".

    ``constraints`` maps C1..C13 to (value, limit), as `ConstraintSet.as_dict` and `Plan.constraints`."""
    parts = []
    for n in names:
        v, lim = constraints[n]
        op = "<=" if SENSE[NAMES.index(n)] > 0 else ">="
        parts.append(f"{n} ({DESCRIPTION[n]}): {v:.4g} violates {op} {lim:.4g}")
    return "; ".join(parts)


def limits_and_scales(limits: Limits, crowd: Drive) -> tuple[np.ndarray, np.ndarray]:
    L = limits
    lim = np.array([0.0, L.h_e_m, L.r_a_m, L.fill_min * L.V_n_m3, L.fill_max * L.V_n_m3,
                    L.v_ra_m_s, L.v_ha_m_s, L.v_r_min_m_s, L.crowd_motor_min_rpm, L.F_ha_N, L.F_ca_N,
                    L.P_ha_W, L.P_ca_W])
    # C1 and C2 are heights: scaled by the margin h_e (0.01 -> 1 mm when h_e = 0.1 m); C8 by the
    # rope speed limit, C9 by the crowd motor speed at the handle speed limit; the rest by their
    # own limits.
    h = L.h_e_m if L.h_e_m > 0 else 0.1
    c9 = float(crowd_speed_rpm(L.v_ha_m_s, 0.0, crowd))
    scale = np.array([h, h, L.r_a_m, L.V_n_m3, L.V_n_m3, L.v_ra_m_s, L.v_ha_m_s, L.v_ra_m_s,
                      c9, L.F_ha_N, L.F_ca_N, L.P_ha_W, L.P_ca_W])
    return lim, scale


def constraint_values(st: DigState, section: Section | None, dipper_bottom_offset_m: float,
                      ground=None, crowd: Drive | None = None) -> np.ndarray:
    """The 13 constrained quantities of a dig (Eq. 19-25), in NAMES order.

    C9 is taken where the deadband and the unipolar reference act, on the crowd motor's speed
    i_c (r_dot / r_p + c_theta theta_dot) (planner.export), not on r_dot: the pinion turns with
    the handle's swing too, so a handle holding still while the dipper swings up still asks the
    motor to turn. Without ``crowd`` (a model check) it falls back to r_dot in m/s.

    ``ground`` = (y_toe, z_toe, slope) is the ground line the toe finder fitted in front of the
    pile; C1 keeps the dipper bottom above it (above z = 0 without it). On tilted ground the toe
    is not at z = 0, and C1 against z = 0 would forbid or allow digging into the floor."""
    y_end, z_end = st.y_m[-1], st.z_m[-1]
    if ground is None:
        floor = 0.0
    else:
        floor = ground[1] + ground[2] * (st.y_m - ground[0])
    h_mf = float(section.height_m(y_end)) if section is not None else 0.0
    v_r = st.rope.speed_m_s
    r_dot = st.joint.r_dot_m_s
    V = st.volume_m3[-1]
    F_h, F_c = st.hoist_force_N, st.crowd_force_N
    # array methods rather than np.max & co.: this runs at every evaluation of the optimiser,
    # where numpy's dispatch costs more than the reductions over a few hundred samples
    return np.array([
        (st.z_m - floor).min() - dipper_bottom_offset_m,
        z_end - h_mf,
        st.joint.r_m.max(),
        V,
        V,
        v_r.max(),
        r_dot.max(),
        v_r.min(),
        r_dot.min() if crowd is None else crowd_speed_rpm(r_dot, st.joint.theta_dot_rad_s, crowd).min(),
        max(F_h.max(), -F_h.min()),
        max(F_c.max(), -F_c.min()),
        np.abs(F_h * v_r).max(),
        np.abs(F_c * r_dot).max(),
    ])
