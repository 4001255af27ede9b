"""Why a dig is infeasible, in the machine's terms.

A list of violated constraints ("C4: 0.09 violates >= 0.128") tells a bench engineer what failed,
not what to change. `explain` turns the least-violating plan's violations into reasons about the
machine and the pile: how much material lies within reach against what C4 asks, how long the
travel needs at the speed limits against the longest t_f of the box, how far the path reaches
against r_a, and so on. Each reason is one sentence; `hil plan` prints them and writes them to
plan.json (`infeasible_reasons`).
"""

from __future__ import annotations

import numpy as np

from planner.geometry import Geometry
from planner.kinematics import joint_motion, rope_state
from planner.resistance import Section
from planner.search_box import QUINTIC_PEAK

GRID_M = 0.01


def material_in_reach_m3(section: Section, toe, geo: Geometry, reach_m: float, width_m: float,
                         y_support_m: tuple[float, float]) -> float:
    """Volume (m^3, over the dipper width) of the pile section above the ground line and within
    the teeth's reach of the crowd shaft: what any dig from this toe could take at most."""
    y = np.arange(toe.y_m, min(geo.O_y_m + reach_m, y_support_m[1]), GRID_M)
    if y.size < 2:
        return 0.0
    ground = toe.z_m + toe.ground_slope * (y - toe.y_m)
    top = section.height_m(y)
    # the reachable disk at each y: z >= O_z - sqrt(R^2 - dy^2)
    dy = y - geo.O_y_m
    z_low = geo.O_z_m - np.sqrt(np.maximum(reach_m ** 2 - dy * dy, 0.0))
    lo = np.maximum(ground, z_low)
    return float(np.trapezoid(np.maximum(top - lo, 0.0), y) * width_m)


def _travel_time_s(plan, geo: Geometry, limits) -> float:
    """Least t_f the speed limits allow for the plan's start-to-end travel (quintic law)."""
    y = np.array([plan.series["teeth_y_m"][0], plan.series["teeth_y_m"][-1]])
    z = np.array([plan.series["teeth_z_m"][0], plan.series["teeth_z_m"][-1]])
    zero = np.zeros(2)
    j = joint_motion(y, z, zero, zero, zero, zero, geo)
    rope = rope_state(j.r_m, j.theta_rad, zero, zero, geo)
    dr, dl = abs(j.r_m[1] - j.r_m[0]), abs(rope.length_m[1] - rope.length_m[0])
    return QUINTIC_PEAK * max(dr / limits.v_ha_m_s, dl / limits.v_ra_m_s)


def explain(plan, box, section: Section, geo: Geometry, rig, pile) -> list[str]:
    """Reasons, in the machine's terms, for each violated constraint of an infeasible plan."""
    L = rig.limits
    c = plan.constraints
    R = L.r_a_m + geo.L_d_m
    out = []
    v = set(plan.violated)
    if "C4" in v:
        avail = material_in_reach_m3(section, pile.toe, geo, R, rig.material.dipper_width_m,
                                     pile.y_support_m)
        need = L.fill_min * L.V_n_m3
        if avail < need:
            out.append(f"face too low or too far for C4: the pile holds {avail:.3f} m^3 (over the "
                       f"dipper's {rig.material.dipper_width_m:g} m width) within the teeth's reach "
                       f"r_a + L_d = {R:.2f} m of the crowd shaft, C4 needs {need:.3f} m^3")
        else:
            out.append(f"the best path fills only {plan.fill_factor:.0%} (C4 needs {L.fill_min:.0%}) "
                       f"although {avail:.3f} m^3 lie within reach: the cut that fills the dipper "
                       "breaks another limit (see the others named)")
    if "C5" in v:
        out.append(f"the path overfills the dipper ({plan.fill_factor:.0%} > {L.fill_max:.0%}): a "
                   "shallower cut breaks another limit")
    if v & {"C6", "C7"}:
        t_need = _travel_time_s(plan, geo, L)
        t_hi = box.t_f_s[1] if box is not None else float("nan")
        which = " and ".join(f"{n} ({'rope' if n == 'C6' else 'handle'} speed "
                             f"{c[n][0]:.3f} > {c[n][1]:.3f} m/s)" for n in ("C6", "C7") if n in v)
        out.append(f"speed limits against the distance: {which}; this travel needs t_f >= {t_need:.1f} s "
                   f"at the limits, the box allows t_f <= {t_hi:.1f} s")
    if "C3" in v:
        out.append(f"out of reach: the path needs a handle extension of {c['C3'][0]:.3f} m, r_a = "
                   f"{L.r_a_m:g} m (C3)")
    if "C2" in v:
        out.append(f"the dig ends {c['C2'][0]:.3f} m above the pile, C2 asks h_e = {L.h_e_m:g} m: "
                   "the end point above the pile is out of reach or the path cannot get there")
    if "C1" in v:
        out.append(f"the dipper goes {-c['C1'][0]:.3f} m below the ground line in front of the toe (C1)")
    if v & {"C8", "C9"}:
        parts = []
        if "C8" in v:
            parts.append(f"the hoist pays rope out at {-c['C8'][0]:.3f} m/s (C8 >= {c['C8'][1]:g})")
        if "C9" in v:
            parts.append(f"the crowd motor is asked to reverse at {-c['C9'][0]:.0f} rpm (C9 >= "
                         f"{c['C9'][1]:g} rpm)")
        out.append("the unipolar speed reference cannot be kept: " + "; ".join(parts))
    for n, what in (("C10", "hoist force"), ("C11", "crowd force"), ("C12", "hoist power"), ("C13", "crowd power")):
        if n in v:
            out.append(f"the drive is too weak for the cut: {what} {c[n][0]:.4g} > {c[n][1]:.4g} ({n})")
    if not out and plan.violated:
        out.append("no start point reached a feasible dig within the evaluation budget")
    return out
