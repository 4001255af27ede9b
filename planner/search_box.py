"""The box the optimiser searches: derived from the machine and the pile (the default), or the
paper's Table 3 (rig `[bounds] preset = "paper"`).

Table 3's end box (1.20-2.25 m forward, 1.60-1.90 m up, 8-16 s, |c6| <= 5) was fitted to the
paper's pile: it digs a steep face close to the machine and little else (a pile 0.2 m farther, or
a 40 degree face, leaves it no feasible point). The machine box asks what any dig of this machine
on this pile must satisfy instead:

* **end point** (p_y, p_z from the start): inside the teeth's reach, |D - O| <= r_a + L_d (C3);
  above the pile by h_e (C2: the section of the fitted surface, held at its last value beyond the
  data's support, so no extrapolation decides it); and such that a path from the toe to it, bowed
  into the face by up to ``BOW_FRACTION`` of its length and kept above the ground line, can cut the
  C4 volume. The box is the bounding box of those end points on a 2 cm grid.
* **t_f**: the quintic time law peaks at 1.875 times the mean speed, so an end point whose handle
  moves by dr and rope by dl needs t_f >= 1.875 max(|dr| / v_ha, |dl| / v_ra) (C6, C7). The box
  spans ``T_FACTOR`` times the least and the largest of these over the end box.
* **c6** (PTP's bump, largest deviation c6 / 64 at mid-stroke): up to ``BOW_FRACTION`` of the
  longest chord (at least ``BOW_MIN_M``), in the scooping directions of Table 3 (c_y6 <= 0 forward, c_z6 >= 0 low), so the
  path can bow into the face instead of following the chord within 7.8 cm.

The end box reaches one grid step past the outermost passing ends (the true edge lies between grid
points). These are sufficient conditions, a guess at where digs lie: when the optimum sits on a
side the machine would allow beyond, `widened` grows the box there for one more search.

When no end point passes, `NoDigInReach` says which requirement failed in the machine's terms.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from planner.errors import UserError
from planner.geometry import Geometry
from planner.kinematics import joint_motion, rope_state
from planner.resistance import Section

GRID_M = 0.02  # [X] end-point grid
X0_BOW = 0.3  # [X] the starting guess bows the path by this share of the largest bow
T_FACTOR = (0.9, 2.5)  # [X] t_f box as multiples of the least / largest chord time
T_MIN_S = 2.0  # [X] no dig shorter than this
BOW_FRACTION = 0.4  # [X] largest bump of the PTP path as a fraction of the chord
BOW_MIN_M = 0.6  # [X] ... and at least this (a short chord still bows into the face)
CUT_SAMPLES = 48  # [X] points along each candidate path for its cut area
QUINTIC_PEAK = 1.875  # peak / mean speed of 10 s^3 - 15 s^4 + 6 s^5


class NoDigInReach(UserError, ValueError):
    """No end point of a dig both in reach, above the pile and cutting enough: why, in the machine's terms."""


@dataclass(frozen=True)
class SearchBox:
    """Bounds of the variables all three methods share, and PTP's c6."""

    c_y6: tuple[float, float]
    c_z6: tuple[float, float]
    p_y_tf_m: tuple[float, float]
    p_z_tf_m: tuple[float, float]
    t_f_s: tuple[float, float]
    preset: str  # "machine" or "paper"
    x0: dict | None = None  # a starting point inside the box (variable -> value), or None
    ends: int = 0  # end points of the grid that passed (machine preset)

    def to_dict(self) -> dict:
        return {"preset": self.preset, "c_y6": list(self.c_y6), "c_z6": list(self.c_z6),
                "p_y_tf_m": list(self.p_y_tf_m), "p_z_tf_m": list(self.p_z_tf_m),
                "t_f_s": list(self.t_f_s)}


def paper_box(bounds) -> SearchBox:
    """Table 3 (the rig's [bounds] c_y6 ... t_f_s)."""
    return SearchBox(tuple(bounds.c_y6), tuple(bounds.c_z6), tuple(bounds.p_y_tf_m),
                     tuple(bounds.p_z_tf_m), tuple(bounds.t_f_s), "paper")


def search_box(bounds, start_yz_m, section: Section, geo: Geometry, limits, width_m: float,
               y_support_m: tuple[float, float], ground) -> SearchBox:
    """The rig's preset: Table 3's box, or the machine box on this pile (ground = the toe
    finder's line (y_toe, z_toe, slope))."""
    if bounds.preset == "paper":
        return paper_box(bounds)
    return machine_box(start_yz_m, section, geo, limits, width_m, y_support_m, ground)


def _height(section: Section, y, y_support_m):
    """Section height, held at its last value beyond the data's support (no extrapolation)."""
    return section.height_m(np.clip(y, y_support_m[0], y_support_m[1]))


def machine_box(start_yz_m, section: Section, geo: Geometry, limits, width_m: float,
                y_support_m: tuple[float, float], ground) -> SearchBox:
    """The box derived from the machine (reach, speed limits) and the pile section."""
    y0, z0 = float(start_yz_m[0]), float(start_yz_m[1])
    R = limits.r_a_m + geo.L_d_m
    ye = np.arange(y0 + 0.1, geo.O_y_m + R + 1e-9, GRID_M)
    ze = np.arange(z0 + 0.1, geo.O_z_m + R + 1e-9, GRID_M)
    Y, Z = np.meshgrid(ye, ze, indexing="ij")
    reach = np.hypot(Y - geo.O_y_m, Z - geo.O_z_m) <= R
    above = Z >= _height(section, Y, y_support_m) + limits.h_e_m
    need = limits.fill_min * limits.V_n_m3 / width_m
    # the cut areas only where the end is in reach and above the pile (the others fail anyway)
    cand = reach & above
    Yc, Zc = Y[cand], Z[cand]
    length = np.maximum(np.hypot(Yc - y0, Zc - z0) * BOW_FRACTION, BOW_MIN_M) / BOW_FRACTION
    # the most a path to each end can cut: the chord bowed down by the largest bump (the PTP bump
    # shape 64 s^3 (1 - s)^3, BOW_FRACTION of the chord at mid-stroke), never below the ground
    # line, against the surface; and what a moderate bow (for the starting guess) cuts
    area = np.zeros(Y.shape)
    area[cand] = _cut_area(section, y0, z0, Yc, Zc, BOW_FRACTION * length, ground, y_support_m)
    cuts = area >= need
    ok = cand & cuts
    if not ok.any():
        raise NoDigInReach(_why_not(reach, above, cuts, area, need, R, geo, limits, width_m))
    Ye, Ze = Y[ok], Z[ok]
    # least time for each end: handle travel and rope travel under C7 and C6
    zero = np.zeros(Ye.size + 1)
    yy, zz = np.append(Ye, y0), np.append(Ze, z0)
    j = joint_motion(yy, zz, zero, zero, zero, zero, geo)
    rope = rope_state(j.r_m, j.theta_rad, zero, zero, geo)
    dr = np.abs(j.r_m[:-1] - j.r_m[-1])
    dl = np.abs(rope.length_m[:-1] - rope.length_m[-1])
    t_need = QUINTIC_PEAK * np.maximum(dr / limits.v_ha_m_s, dl / limits.v_ra_m_s)
    t_lo = max(T_MIN_S, T_FACTOR[0] * float(t_need.min()))
    t_hi = max(T_FACTOR[1] * float(t_need.max()), t_lo + 4.0)
    chord_len = float(np.max(np.hypot(Ye - y0, Ze - z0)))
    c_max = 64.0 * max(BOW_FRACTION * chord_len, BOW_MIN_M)
    # a starting point: the end whose chord alone comes nearest the nominal fill, reached
    # unhurried, bowing moderately into the face
    sel = ok[cand]
    a_mid = _cut_area(section, y0, z0, Ye, Ze, X0_BOW * BOW_FRACTION * length[sel], ground, y_support_m)
    best = int(np.argmin(np.abs(a_mid - limits.V_n_m3 / width_m) + 1e-3 * t_need))
    x0 = {"c_y6": -X0_BOW * c_max, "c_z6": X0_BOW * c_max, "p_y_tf_m": float(Ye[best] - y0),
          "p_z_tf_m": float(Ze[best] - z0), "t_f_s": float(min(max(1.4 * t_need[best], t_lo), t_hi))}
    # the box reaches one grid step beyond the outermost passing ends: the true edge of the ends
    # that pass lies between grid points, and a box cut at the last one clips digs that end on
    # the edge of reach (C3 itself keeps the optimum in reach)
    return SearchBox((-c_max, 0.0), (0.0, c_max),
                     (max(float(Ye.min() - y0) - GRID_M, 0.0), float(Ye.max() - y0) + GRID_M),
                     (max(float(Ze.min() - z0) - GRID_M, 0.0), float(Ze.max() - z0) + GRID_M),
                     (t_lo, t_hi), "machine", x0, int(ok.sum()))


# the sides of the machine box an optimum may press against although the machine would allow more:
# the bump's outer bounds, the end box's four sides, the slow end of t_f. Not the bump's zero
# sides (the scooping direction is the box's design) nor t_f's fast end (the speed limits, C6 and
# C7, forbid faster digs anyway).
WIDEN_SIDES = (("c_y6", 0), ("c_z6", 1), ("p_y_tf_m", 0), ("p_y_tf_m", 1), ("p_z_tf_m", 0),
               ("p_z_tf_m", 1), ("t_f_s", 1))
AT_BOUND_UNIT = 2e-3  # [X] an optimum this close to a side (in the unit box) sits on it


def widened(box: SearchBox, variables, lower, upper, x) -> SearchBox | None:
    """The machine box grown by its own width on each side the optimum x sits on (None if it
    sits on none, or for another preset).

    The machine box is a guess at where digs lie, drawn from sufficient conditions (the cut of a
    bowed chord, a few times the chord time); an optimum on its side says the guess cut the
    feasible set there, e.g. a marginal pile whose only feasible digs are slower than
    T_FACTOR[1] chord times (C8 and C9 bound the rope's and crowd motor's reversal speed, which
    falls as 1 / t_f). One more search in the grown box finds the digs beyond it."""
    if box.preset != "machine":
        return None
    idx = {n: i for i, n in enumerate(variables)}
    grown = {}
    for name, side in WIDEN_SIDES:
        if name not in idx:
            continue
        i = idx[name]
        width = float(upper[i] - lower[i])
        u = (float(x[i]) - float(lower[i])) / width
        if (u <= AT_BOUND_UNIT) if side == 0 else (u >= 1.0 - AT_BOUND_UNIT):
            lo, hi = grown.get(name, getattr(box, name))
            if side == 0:
                lo = max(lo - width, 0.0) if name.startswith("p_") else lo - width
            else:
                hi = hi + width
            grown[name] = (lo, hi)
    if not grown or all(grown[n] == getattr(box, n) for n in grown):
        return None
    return dataclasses.replace(box, **grown, preset="machine")


def _cut_area(section, y0, z0, ye, ze, bow_m, ground, y_support_m, n: int = CUT_SAMPLES):
    """Area (m^2) between the surface and a path from (y0, z0) to each end (ye[i], ze[i]): the
    chord bowed by bow_m[i] * 64 s^3 (1 - s)^3 into the pile (forward, down, or both at 45
    degrees: the PTP bump acts in y and z; the largest of the three), held above the ground line
    (y_t, z_t, slope)."""
    frac = np.linspace(0.0, 1.0, n)
    bump = 64.0 * frac ** 3 * (1.0 - frac) ** 3
    ys = y0 + (ye - y0)[:, None] * frac  # (ends, n)
    zc = z0 + (ze - z0)[:, None] * frac
    b = bow_m[:, None] * bump
    best = np.zeros(ye.shape)
    for fy, fz in ((1.0, 0.0), (0.0, 1.0), (math.sqrt(0.5), math.sqrt(0.5))):
        yp = ys + fy * b if fy else ys  # the bowed path's points
        zp = zc - fz * b
        floor = ground[1] + ground[2] * (yp - ground[0])
        depth = np.maximum(_height(section, yp, y_support_m) - np.maximum(zp, floor), 0.0)
        best = np.maximum(best, np.trapezoid(depth, axis=-1) * ((ye - y0) / (n - 1)))
    return best


def _why_not(reach, above, cuts, area, need, R, geo, limits, width_m) -> str:
    """The reason no end point passed, in the machine's terms."""
    if not (reach & above).any():
        return (f"the pile stands higher than the dipper reaches: no point {limits.h_e_m:g} m above the "
                f"pile (C2) lies within r_a + L_d = {R:.2f} m of the crowd shaft (C3)")
    best = float(np.max(np.where(reach & above, area, 0.0)))
    return (f"the face is too low or too far to fill the dipper: a cut from the toe to any end point "
            f"in reach and {limits.h_e_m:g} m above the pile, bowed into the face by up to "
            f"{BOW_FRACTION:.0%} of its length, takes at most {best * width_m:.3f} m^3; C4 needs "
            f"{need * width_m:.3f} m^3 ({limits.fill_min:.0%} of V_n = {limits.V_n_m3:g} m^3)")
