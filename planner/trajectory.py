"""Teeth trajectories of the three planners: PTP (Eq. 6-8), TVP (Eq. 28) and LS (Eq. 29).

Each method maps its decision vector x to a `TeethPath` sampled at n points from the start pose
(positions, velocities and accelerations in closed form, so no numerical differentiation sits in
the optimiser's loop). The optimiser works in the unit box; `Method.lower/upper` map it to x.

PTP, Eq. 8 in closed form. With zero speed and acceleration at both ends (Eq. 7 as printed pairs
the conditions wrongly; both y and z start and stop at rest) and p(0) = 0, the degree-6
polynomial of Eq. 6 is, in normalised time s = t/T (T = t_f),

    p(s) = P (10 s^3 - 15 s^4 + 6 s^5) + c6 s^3 (s - 1)^3,

which is Eq. 8's c_3, c_4, c_5 with c_7 = c_8 = ... = 0. c6 here is the coefficient in
normalised time (c6_seconds = c6 / T^6): only there do Table 3's bounds (-5..0, 0..5) make sense,
the largest bump being c6/64 at mid-stroke. c_y6 <= 0 pushes the teeth forward and c_z6 >= 0
keeps them lower mid-stroke: a crowd-first, scooping path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from planner.params import Bounds


@dataclass(frozen=True)
class TeethPath:
    """Teeth position (m), velocity (m/s) and acceleration (m/s^2) at times t_s."""

    t_s: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    vy_m_s: np.ndarray
    vz_m_s: np.ndarray
    ay_m_s2: np.ndarray
    az_m_s2: np.ndarray


def _quintic(s):
    """sigma(s) = 10 s^3 - 15 s^4 + 6 s^5 and its first two derivatives in s."""
    s2 = s * s
    return (s2 * s * (10.0 - 15.0 * s + 6.0 * s2), s2 * (30.0 - 60.0 * s + 30.0 * s2),
            s * (60.0 - 180.0 * s + 120.0 * s2))


def _bump(s):
    """q(s) = s^3 (s - 1)^3 = s^6 - 3 s^5 + 3 s^4 - s^3 and its first two derivatives."""
    s2 = s * s
    s3 = s2 * s
    m = s - 1.0
    return (s3 * m * m * m, 6.0 * s3 * s2 - 15.0 * s2 * s2 + 12.0 * s3 - 3.0 * s2,
            30.0 * s2 * s2 - 60.0 * s3 + 36.0 * s2 - 6.0 * s)


@lru_cache(maxsize=16)
def _ptp_basis(n: int):
    """s on n points with sigma, q and their derivatives: fixed for a sample count, so the
    optimiser's evaluations only combine them (read-only arrays)."""
    s = np.linspace(0.0, 1.0, n)
    out = (s, *_quintic(s), *_bump(s))
    for a in out:
        a.setflags(write=False)
    return out


def ptp_path(x, start_yz_m, n: int) -> TeethPath:
    """Eq. 6-8: x = [c_y6, c_z6, p_y(t_f), p_z(t_f), t_f]; displacements from the start pose."""
    cy, cz, Py, Pz, T = (float(v) for v in x)
    s, sg, sg1, sg2, q, q1, q2 = _ptp_basis(int(n))
    iT, iT2 = 1.0 / T, 1.0 / (T * T)
    return TeethPath(
        s * T,
        start_yz_m[0] + Py * sg + cy * q, start_yz_m[1] + Pz * sg + cz * q,
        (Py * sg1 + cy * q1) * iT, (Pz * sg1 + cz * q1) * iT,
        (Py * sg2 + cy * q2) * iT2, (Pz * sg2 + cz * q2) * iT2,
    )


def _trapezoid(t, t1: float, t2: float, T: float, P: float):
    """Eq. 28 with v_0 = 0: accelerate at a1 to v_u by t1, cruise to t2, decelerate to 0 at T.

    The cruise speed follows from the displacement P: v_u = 2 P / (T + t2 - t1), a1 = v_u / t1,
    a2 = v_u / (T - t2). Returns position, velocity and acceleration."""
    vu = 2.0 * P / (T + t2 - t1)
    a1, a2 = vu / t1, vu / (T - t2)
    p1 = 0.5 * a1 * t1 * t1
    p2 = p1 + vu * (t2 - t1)
    ph1, ph3 = t < t1, t >= t2
    dt3 = t - t2
    pos = np.where(ph1, 0.5 * a1 * t * t, np.where(ph3, p2 + vu * dt3 - 0.5 * a2 * dt3 * dt3,
                                                    p1 + vu * (t - t1)))
    vel = np.where(ph1, a1 * t, np.where(ph3, vu - a2 * dt3, vu))
    acc = np.where(ph1, a1, np.where(ph3, -a2, 0.0))
    return pos, vel, acc


def tvp_accelerations(x) -> tuple[float, float]:
    """a_y1, a_z1 (m/s^2) of a TVP decision vector (the paper's variables, derived)."""
    fy1, fy2, Py, fz1, fz2, Pz, T = (float(v) for v in x)
    out = []
    for f1, f2, P in ((fy1, fy2, Py), (fz1, fz2, Pz)):
        t1, t2 = f1 * T, f2 * T
        out.append(2.0 * P / (T + t2 - t1) / t1)
    return out[0], out[1]


def tvp_path(x, start_yz_m, n: int) -> TeethPath:
    """Eq. 28 in y and z: x = [f_y1, f_y2, p_y(t_f), f_z1, f_z2, p_z(t_f), t_f].

    The paper's [t_y1, t_y2, a_y1, t_z1, t_z2, a_z1, t_f] reparametrised one to one: switching
    times as fractions of t_f (so t_1 < t_2 < t_f holds everywhere in the box) and the
    displacement instead of a_1 (so the end pose has Table 3's bounds, as for PTP)."""
    fy1, fy2, Py, fz1, fz2, Pz, T = (float(v) for v in x)
    t = np.linspace(0.0, T, n)
    py, vy, ay = _trapezoid(t, fy1 * T, fy2 * T, T, Py)
    pz, vz, az = _trapezoid(t, fz1 * T, fz2 * T, T, Pz)
    return TeethPath(t, start_yz_m[0] + py, start_yz_m[1] + pz, vy, vz, ay, az)


def ls_path(x, start_yz_m, n: int, pivot_yz_m) -> TeethPath:
    """Eq. 29, a logarithmic spiral rho = rho_0 exp(theta_p cot(delta)) through the start pose.

    x = [rho_0 (m), theta_p (sweep, rad), delta (cutting angle, rad), t_f (s)]. The pole lies on
    the line from the start pose towards the crowd shaft O (`pivot_yz_m`), rho_0 from the start, so
    the spiral turns about the shaft the way the handle does. The polar angle follows the quintic
    time law (rest to rest), which is what makes t_f a variable."""
    rho0, sweep, delta, T = (float(v) for v in x)
    sy, sz = start_yz_m
    dy, dz = pivot_yz_m[0] - sy, pivot_yz_m[1] - sz
    dist = math.hypot(dy, dz)
    pole_y, pole_z = sy + rho0 * dy / dist, sz + rho0 * dz / dist
    phi0 = math.atan2(sz - pole_z, sy - pole_y)
    k = 1.0 / math.tan(delta)
    s = np.linspace(0.0, 1.0, n)
    sg, sg1, sg2 = _quintic(s)
    phi = phi0 + sweep * sg
    phid = sweep * sg1 / T
    phidd = sweep * sg2 / (T * T)
    rho = rho0 * np.exp((phi - phi0) * k)
    c, sn = np.cos(phi), np.sin(phi)
    # dX/dphi = rho [k e_rad + e_tan], d2X/dphi2 = rho [(k^2 - 1) e_rad + 2 k e_tan]
    d1y, d1z = rho * (k * c - sn), rho * (k * sn + c)
    d2y, d2z = rho * ((k * k - 1.0) * c - 2.0 * k * sn), rho * ((k * k - 1.0) * sn + 2.0 * k * c)
    return TeethPath(s * T, pole_y + rho * c, pole_z + rho * sn, d1y * phid, d1z * phid,
                     d2y * phid * phid + d1y * phidd, d2z * phid * phid + d1z * phidd)


@dataclass(frozen=True)
class Method:
    """A planner: its decision variables, their box, and the path they describe."""

    name: str
    variables: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    path: Callable[[np.ndarray, tuple[float, float], int], TeethPath]
    x0_unit: np.ndarray  # starting point of the search, in the unit box

    def decode(self, u) -> np.ndarray:
        """Unit box -> decision vector."""
        return self.lower + (self.upper - self.lower) * np.asarray(u, dtype=float)

    def encode(self, x) -> np.ndarray:
        return (np.asarray(x, dtype=float) - self.lower) / (self.upper - self.lower)


def make_method(name: str, bounds: Bounds, start_yz_m, pivot_yz_m, box=None) -> Method:
    """The PTP, TVP or LS method with its box: `box` (a planner.search_box.SearchBox; Table 3,
    the rig's bounds, when None) for PTP and for the end pose and t_f that all share; rig
    bounds.tvp_* and bounds.ls_* ([X]) for the baselines' own variables."""
    if box is None:
        box = bounds
    py, pz, tf = box.p_y_tf_m, box.p_z_tf_m, box.t_f_s
    if name == "ptp":
        lo = np.array([box.c_y6[0], box.c_z6[0], py[0], pz[0], tf[0]])
        hi = np.array([box.c_y6[1], box.c_z6[1], py[1], pz[1], tf[1]])
        return Method("ptp", ("c_y6", "c_z6", "p_y_tf_m", "p_z_tf_m", "t_f_s"), lo, hi,
                      ptp_path, np.full(5, 0.5))
    if name == "tvp":
        s1, s2 = bounds.tvp_switch_1_frac, bounds.tvp_switch_2_frac
        lo = np.array([s1[0], s2[0], py[0], s1[0], s2[0], pz[0], tf[0]])
        hi = np.array([s1[1], s2[1], py[1], s1[1], s2[1], pz[1], tf[1]])
        return Method("tvp", ("t_y1_frac", "t_y2_frac", "p_y_tf_m", "t_z1_frac", "t_z2_frac",
                              "p_z_tf_m", "t_f_s"), lo, hi, tvp_path, np.full(7, 0.5))
    if name == "ls":
        dist = math.hypot(pivot_yz_m[0] - start_yz_m[0], pivot_yz_m[1] - start_yz_m[1])
        rf, sw, ca = bounds.ls_rho0_frac, bounds.ls_sweep_deg, bounds.ls_cutting_angle_deg
        lo = np.array([rf[0] * dist, math.radians(sw[0]), math.radians(ca[0]), tf[0]])
        hi = np.array([rf[1] * dist, math.radians(sw[1]), math.radians(ca[1]), tf[1]])
        pivot = (float(pivot_yz_m[0]), float(pivot_yz_m[1]))

        def path(x, start, n):
            return ls_path(x, start, n, pivot)

        return Method("ls", ("rho_0_m", "theta_p_rad", "delta_rad", "t_f_s"), lo, hi, path,
                      np.full(4, 0.5))
    raise ValueError(f"unknown method {name!r} (ptp, tvp or ls)")


METHOD_NAMES = ("ptp", "tvp", "ls")


def initial_unit(method: Method, start_yz_m, pivot_yz_m, reach_m: float, x0: dict | None = None) -> np.ndarray:
    """Starting point of the search in the unit box: a deep, slow, crowd-first dig.

    With `x0` (the machine box's guess: the end whose chord cuts about V_n, an unhurried t_f, a
    moderate bow) its variables are taken as they are. Otherwise (Table 3's box) the end pose is
    the farthest within reach at the lowest allowed height, the bump terms (PTP) or switching
    times (TVP) push the teeth forward early and keep them low, and t_f is long, so the first path
    cuts into the pile: above the pile the loaded volume, and so C4, is flat zero and gives COBYLA
    no direction. LS starts in the middle of its box (and x0's t_f)."""
    idx = {n: i for i, n in enumerate(method.variables)}
    if x0 is not None:
        u = np.full(len(method.variables), 0.5)
        if method.name == "tvp":
            u[idx["t_y1_frac"]], u[idx["t_y2_frac"]] = 0.1, 0.1
            u[idx["t_z1_frac"]], u[idx["t_z2_frac"]] = 0.9, 0.9
        for name, value in x0.items():
            if name in idx:
                i = idx[name]
                u[i] = (value - method.lower[i]) / (method.upper[i] - method.lower[i])
        return np.clip(u, 0.0, 1.0)
    if method.name == "ls":
        return np.full(len(method.variables), 0.5)
    u = np.full(len(method.variables), 0.5)
    pz_lo = method.lower[idx["p_z_tf_m"]]
    z_end = start_yz_m[1] + pz_lo
    dz = z_end - pivot_yz_m[1]
    far = pivot_yz_m[0] + math.sqrt(max(reach_m ** 2 - dz * dz, 0.0)) - start_yz_m[0]
    iy = idx["p_y_tf_m"]
    u[iy] = float(np.clip((0.97 * far - method.lower[iy]) / (method.upper[iy] - method.lower[iy]), 0.05, 0.95))
    u[idx["p_z_tf_m"]] = 0.1
    u[idx["t_f_s"]] = 0.9
    if method.name == "ptp":
        u[idx["c_y6"]] = 0.1  # c_y6 near its lower bound (-5): forward early
        u[idx["c_z6"]] = 0.9  # c_z6 near its upper bound (+5): low mid-stroke
    else:
        u[idx["t_y1_frac"]], u[idx["t_y2_frac"]] = 0.1, 0.1
        u[idx["t_z1_frac"]], u[idx["t_z2_frac"]] = 0.9, 0.9
    return u
