"""Plan a dig: pile surface -> start pose at the toe -> PTP (or TVP, LS) optimisation -> `Plan`.

`plan_dig` is what the command line, the HIL session and the benchmarks call. A plan carries the
optimum (J, J1-J3, V, fill factor, t_f, energy per volume), the 13 constraint values with their
limits, the solver report and convergence history (Fig. 11), the time series of the dig on a fine
grid (Fig. 12) and, as `plan.profile`, the setpoint table sampled at the PLC cycle.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from planner.constraints import DESCRIPTION, NAMES, SENSE
from planner.errors import UserError
from planner.export import crowd_speed_rpm, hoist_speed_rpm, to_profile
from planner.geometry import Geometry
from planner.optimize import DigProblem, Solution, StartResult, solve_multistart, start_points
from planner.profile import SetpointProfile
from planner.resistance import Section
from planner.search_box import NoDigInReach, SearchBox, paper_box, search_box, widened
from planner.start import StartPose, Toe, start_pose, toe_from_points, toe_from_section
from planner.surface import Surface
from planner.trajectory import METHOD_NAMES, initial_unit, make_method, tvp_accelerations

log = logging.getLogger(__name__)

SERIES_DT_S = 0.01  # fine grid of plan.series (s); the profile is resampled to the PLC cycle


class PlanError(UserError, ValueError):
    """An infeasible dig: the message lists each violated constraint, its value and its limit."""

    def __init__(self, message: str, plan: Plan | None = None):
        super().__init__(message)
        self.plan = plan


@dataclass(frozen=True)
class Plan:
    method: str
    feasible: bool
    J: float
    J1: float
    J2: float
    J3: float
    V_m3: float
    fill_factor: float
    t_f_s: float
    E_per_kWh_m3: float
    E_h_J: float
    E_c_J: float
    constraints: dict[str, tuple[float, float]]
    violated: list[str]
    evaluations: int
    solve_time_s: float
    history: np.ndarray
    history_violation: np.ndarray
    x: dict[str, float]
    start: StartPose
    surface: Surface
    surface_fit: object | None
    series: dict[str, np.ndarray]
    slack_rope_samples: int
    singular_samples: int
    rig: object = field(repr=False)
    solver_message: str = ""
    box: SearchBox | None = None
    starts: tuple[StartResult, ...] = ()
    reasons: tuple[str, ...] = ()  # why the dig is infeasible, in the machine's terms (empty if feasible)

    @property
    def start_yz_m(self) -> tuple[float, float]:
        return (self.start.y_m, self.start.z_m)

    @cached_property
    def profile(self) -> SetpointProfile:
        """The setpoint table at the PLC cycle (planned rpm, mA, counts, forces, ...)."""
        meta = {"method": self.method, "V_m3": self.V_m3, "fill_factor": self.fill_factor,
                "J": self.J, "J1": self.J1, "J2": self.J2, "J3": self.J3, "t_f_s": self.t_f_s,
                "E_per_kWh_m3": self.E_per_kWh_m3, "feasible": self.feasible,
                "start_y_m": self.start.y_m, "start_z_m": self.start.z_m}
        return to_profile(self.series, self.rig, meta)

    def to_json_dict(self) -> dict:
        """The plan.json entry of this plan."""
        fit = None
        if self.surface_fit is not None:
            f = self.surface_fit
            fit = {"k": int(f.k), "r2": _finite(f.r2), "rmse_m": _finite(f.rmse_m)}
            for extra in ("holdout_r2", "fit_time_s"):  # nan (no hold-out) is null in plan.json
                if getattr(f, extra, None) is not None:
                    fit[extra] = _finite(getattr(f, extra))
        cons = {}
        for i, n in enumerate(NAMES):
            v, lim = self.constraints[n]
            cons[n] = {"value": _finite(v), "limit": lim, "sense": "<=" if SENSE[i] > 0 else ">=",
                       "ok": n not in self.violated, "meaning": DESCRIPTION[n]}
        return {
            "method": self.method, "feasible": self.feasible,
            "J": _finite(self.J), "J1": self.J1, "J2": _finite(self.J2), "J3": _finite(self.J3),
            "V_m3": self.V_m3, "fill_factor": self.fill_factor, "t_f_s": self.t_f_s,
            "E_per_kWh_m3": _finite(self.E_per_kWh_m3), "E_h_J": self.E_h_J, "E_c_J": self.E_c_J,
            "constraints": cons, "violated": list(self.violated),
            "evaluations": self.evaluations, "solve_time_s": self.solve_time_s,
            "decision": self.x, "solver_message": self.solver_message,
            "start": {"y_m": self.start.y_m, "z_m": self.start.z_m, "source": self.start.source,
                      "toe_y_m": self.start.toe_y_m, "toe_z_m": self.start.toe_z_m,
                      "distance_to_toe_m": self.start.distance_to_toe_m},
            "slack_rope_samples": self.slack_rope_samples, "singular_samples": self.singular_samples,
            "surface": self.surface.to_dict(), "surface_fit": fit,
            "toe": _toe_dict(self.start.toe),
            "search_box": self.box.to_dict() if self.box is not None else None,
            "multistart": starts_summary(self.starts),
            "infeasible_reasons": list(self.reasons),
            "history_J": [_finite(v) for v in self.history],
        }

    def summary_line(self) -> str:
        """One line for `hil plan`: outcome, figures, the starts' spread, the start pose."""
        ok = "feasible" if self.feasible else "INFEASIBLE (" + ", ".join(self.violated) + ")"
        spread = ""
        ms = starts_summary(self.starts)
        if ms and ms["count"] > 1:
            # the spread is the screening runs'; the best few are then polished (the plan's J)
            spread = (f"; {ms['feasible']}/{ms['count']} starts feasible"
                      + (f" (screened: J {ms['J']['min']:.4f}-{ms['J']['max']:.4f}, fill "
                         f"{ms['fill_factor']['min']:.1%}-{ms['fill_factor']['max']:.1%})" if ms["feasible"] else "")
                      + (f", {ms['polished']} polished" if ms["polished"] else ""))
        toe = self.start.toe
        toe_s = f", toe y = {toe.y_m:.3f} +- {toe.sigma_m:.3f} m from the {toe.source}" if toe is not None else ""
        return (f"{self.method}: {ok}, J = {self.J:.4f}, V = {self.V_m3:.4f} m^3 (fill {self.fill_factor:.1%}), "
                f"t_f = {self.t_f_s:.2f} s, E_per = {self.E_per_kWh_m3:.4f} kWh/m^3, {self.evaluations} "
                f"evaluations in {self.solve_time_s:.3f} s{spread}, start y = {self.start.y_m:.3f} m, "
                f"z = {self.start.z_m:.3f} m ({self.start.source}{toe_s})")


def _toe_dict(toe: Toe | None) -> dict | None:
    if toe is None:
        return None
    return {"y_m": toe.y_m, "z_m": toe.z_m, "sigma_m": toe.sigma_m, "ground_slope": toe.ground_slope,
            "face_deg": toe.face_deg, "source": toe.source, "points": toe.points, "band_m": toe.band_m}


def starts_summary(starts) -> dict | None:
    """The spread of J and fill over the starts of a multi-start (plan.json "multistart")."""
    if not starts:
        return None
    search = [s for s in starts if s.stage == "search"]
    feas = [s for s in search if s.feasible]

    def spread(vals):
        return {"min": float(np.min(vals)), "median": float(np.median(vals)), "max": float(np.max(vals))}

    return {
        "count": len(search), "feasible": len(feas),
        "polished": sum(s.stage == "polish" for s in starts),
        "widened": sum(s.stage == "widen" for s in starts),
        "J": spread([s.J for s in feas]) if feas else None,
        "fill_factor": spread([s.fill_factor for s in feas]) if feas else None,
        "runs": [{"stage": s.stage, "J": _finite(s.J), "fill_factor": _finite(s.fill_factor), "feasible": s.feasible,
                  "violation": _finite(s.violation), "evaluations": s.evaluations,
                  "solve_time_s": s.solve_time_s} for s in starts],
    }


def _finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def crop_points(points, rig, source: str = "point cloud") -> np.ndarray:
    """The cloud inside the rig's [surface] crop box (CloudError naming `source` if empty)."""
    from planner.cloud import check_points, crop_to_rig

    return crop_to_rig(check_points(points, source), rig.surface, source)


def fit_points(points, rig, k: int | None = None, source: str = "point cloud"):
    """Crop a cloud to the rig's box and fit the PRS surface at order k (default rig.surface.default_k)."""
    return _fit_cropped(crop_points(points, rig, source), rig, k, source)


def _fit_cropped(P, rig, k, source):
    from planner.prs import fit_surface

    # k = 0 is a wrong order for fit_surface to refuse, not "use the default"
    k = rig.surface.default_k if k is None else int(k)
    return fit_surface(P, k, holdout_fraction=rig.surface.holdout_fraction, source=source)


@dataclass(frozen=True)
class Pile:
    """What the planner knows of the pile: the fitted surface (and its fit), the toe found in
    the data, and the y extent of the data the surface may be trusted over."""

    surface: Surface
    fit: object | None
    toe: Toe
    y_support_m: tuple[float, float]


def prepare_pile(points_or_surface, rig, k: int | None = None, source: str = "point cloud") -> Pile:
    """Crop and fit a cloud and find its toe in the points (a Pile passes through). Given only a
    Surface, the toe comes from its section over the surface's own support."""
    if isinstance(points_or_surface, Pile):
        return points_or_surface
    if isinstance(points_or_surface, Surface):
        surface = points_or_surface
        support = (surface.y_c - surface.y_s, surface.y_c + surface.y_s)
        toe = toe_from_section(Section.of(surface, rig.dig.plane_x_m), support)
        return Pile(surface, None, toe, support)
    P = crop_points(points_or_surface, rig, source)
    fit = _fit_cropped(P, rig, k, source)
    toe = toe_from_points(P, rig.dig.plane_x_m)
    y = P[:, 1]
    return Pile(fit.surface, fit, toe, (float(y.min()), float(y.max())))


def reach_m(rig) -> float:
    """Largest teeth distance from the crowd shaft: r_a + L_d."""
    return rig.limits.r_a_m + rig.structure.L_d_m


def plan_dig(surface_or_points, rig, method: str = "ptp", start_yz_m=None, k: int | None = None,
             *, check: bool = True, x0_unit=None, source: str = "point cloud",
             starts: int | None = None) -> Plan:
    """Plan a dig with `method` ("ptp", "tvp" or "ls") on a point cloud (N x 3: cropped, fitted at
    order k, toe found in the points), a `Pile` (from `prepare_pile`) or a bare Surface. The start
    is the toe unless `start_yz_m` (or rig dig.start = "fixed") fixes it; a fixed start away from
    the toe raises StartPoseError.

    The box is the rig's [bounds] preset (planner.search_box); COBYLA runs from `starts` points
    (default rig optimizer.starts; preset "paper" runs one, or x0_unit alone if given) and the best
    feasible is kept. With check (the default) an infeasible optimum raises PlanError naming the
    violated constraints and why, in the machine's terms; check=False returns it (feasible=False,
    `reasons` filled) for inspection. `source` names the cloud in crop and fit errors."""
    if method not in METHOD_NAMES:
        raise PlanError(f"unknown planning method {method!r}: use one of {', '.join(METHOD_NAMES)}")
    pile = prepare_pile(surface_or_points, rig, k, source)
    surface, fit = pile.surface, pile.fit
    geo = Geometry.from_structure(rig.structure)
    section = Section.of(surface, rig.dig.plane_x_m)
    fixed = start_yz_m
    if fixed is None and rig.dig.start == "fixed":
        fixed = (rig.dig.start_y_m, rig.dig.start_z_m)
    start = start_pose(section, geo, reach_m(rig), fixed, rig.dig.toe_tolerance_m, toe=pile.toe)
    yz = (start.y_m, start.z_m)
    ground = (pile.toe.y_m, pile.toe.z_m, pile.toe.ground_slope)
    pre = []
    try:
        box = search_box(rig.bounds, yz, section, geo, rig.limits, rig.material.dipper_width_m,
                         pile.y_support_m, ground)
    except NoDigInReach as exc:
        # no end point can make the dig: Table 3's box still gives a least-violating plan to inspect
        pre.append(str(exc))
        box = paper_box(rig.bounds)
    m = make_method(method, rig.bounds, yz, geo.O, box)

    def factory():
        return DigProblem(m, yz, geo, section, rig, ground=ground)

    if x0_unit is not None:
        u = np.asarray(x0_unit, dtype=float)[None, :]
    else:
        x0 = initial_unit(m, yz, geo.O, reach_m(rig), box.x0)
        n = 1 if rig.bounds.preset == "paper" else int(starts or rig.optimizer.starts)
        u = start_points(x0, n, rig.optimizer.seed)
    opt = rig.optimizer
    if opt.screen_samples and len(u) > 1:
        # search every start on a coarser time grid, then polish the best few on the full one.
        # TVP's trapezoids bend at the switching times (J and the speeds are not smooth in them):
        # its screen has to end nearer the basin's bottom to rank the basins right
        screen_xtol = opt.tvp_screen_xtol if method == "tvp" else opt.screen_xtol

        def coarse():
            return DigProblem(m, yz, geo, section, rig, samples=opt.screen_samples, ground=ground,
                              xtol_unit=screen_xtol, retargets=0)

        _, _, screened, screen_hist = solve_multistart(coarse, u, opt.workers)
        order = sorted(range(len(screened)), key=lambda i: ((0, screened[i].J, i) if screened[i].feasible
                                                            else (1, screened[i].violation, i)))
        best_u = np.array([m.encode(screened[i].x) for i in order[:opt.polish]])
        problem, sol, polished, polish_hist = solve_multistart(factory, best_u, opt.workers)
        runs = screened + [dataclasses.replace(r, stage="polish") for r in polished]
        histories = screen_hist + polish_hist
    else:
        problem, sol, runs, histories = solve_multistart(factory, u, opt.workers)
    grown = widened(box, m.variables, m.lower, m.upper, sol.x)
    if grown is not None:
        # the optimum sits on a side of the machine box: search once more in the box grown there
        m2 = make_method(method, rig.bounds, yz, geo.O, grown)
        p2, s2, r2, h2 = solve_multistart(lambda: DigProblem(m2, yz, geo, section, rig, ground=ground),
                                          m2.encode(sol.x)[None, :])
        runs = runs + [dataclasses.replace(r, stage="widen") for r in r2]
        histories = histories + h2
        if _rank(s2, p2) < _rank(sol, problem):
            problem, sol, box = p2, s2, grown
    # the convergence history of every start in turn (Fig. 11), and their total effort
    sol = dataclasses.replace(sol, solve_time_s=float(sum(r.solve_time_s for r in runs)),
                              evaluations=int(sum(r.evaluations for r in runs)),
                              history_J=np.concatenate([r.history_J for r in histories]),
                              history_violation=np.concatenate([r.history_violation for r in histories]))
    plan = _make_plan(sol, problem, start, surface, fit, rig, box, tuple(runs))
    if not plan.feasible:
        from planner.feasibility import explain

        plan = dataclasses.replace(plan, reasons=tuple(pre + explain(plan, box, section, geo, rig, pile)))
    if check and not plan.feasible:
        raise PlanError(infeasible_message(plan), plan)
    return plan


def _rank(sol: Solution, problem: DigProblem):
    """Order of two optima: feasible before infeasible, then by J, or by the largest violation."""
    if sol.feasible:
        return (0, float(sol.best.objective.J))
    return (1, float(max(0.0, np.nanmax(sol.best.constraints.scaled))))


def infeasible_message(plan: Plan) -> str:
    """The one-line refusal of an infeasible plan: the reasons, then the violated constraints."""
    from planner.constraints import describe_violations

    why = "; ".join(plan.reasons)
    return (f"{plan.method.upper()} dig infeasible after {plan.evaluations} evaluations from "
            f"{max(len(plan.starts), 1)} start(s) (start y={plan.start.y_m:.3f} m, z={plan.start.z_m:.3f} m): "
            + (why + ". Violated: " if why else "")
            + describe_violations(plan.constraints, plan.violated))


def _make_plan(sol: Solution, problem: DigProblem, start: StartPose, surface: Surface, fit, rig,
               box: SearchBox | None = None, starts: tuple = ()) -> Plan:
    best = sol.best
    t_f = float(best.path.t_s[-1])
    n_fine = max(rig.optimizer.samples, int(math.ceil(t_f / SERIES_DT_S)) + 1)
    ev = problem.evaluate_x(sol.x, n=n_fine)
    st = ev.state
    series = {
        "t_s": st.t_s, "teeth_y_m": st.y_m, "teeth_z_m": st.z_m,
        "teeth_vy_m_s": st.vy_m_s, "teeth_vz_m_s": st.vz_m_s,
        "teeth_ay_m_s2": ev.path.ay_m_s2, "teeth_az_m_s2": ev.path.az_m_s2,
        "r_m": st.joint.r_m, "theta_rad": st.joint.theta_rad,
        "rope_length_m": st.rope.length_m, "rope_speed_m_s": st.rope.speed_m_s,
        "handle_speed_m_s": st.joint.r_dot_m_s, "theta_dot_rad_s": st.joint.theta_dot_rad_s,
        "hoist_force_N": st.hoist_force_N, "crowd_force_N": st.crowd_force_N,
        "hoist_power_W": st.hoist_power_W, "crowd_power_W": st.crowd_power_W,
        "volume_m3": st.volume_m3, "cut_depth_m": st.depth_m,
        "surface_z_m": problem.section.height_m(st.y_m),
        "hoist_speed_rpm": hoist_speed_rpm(st.rope.speed_m_s, rig.drives.hoist),
        "crowd_speed_rpm": crowd_speed_rpm(st.joint.r_dot_m_s, st.joint.theta_dot_rad_s,
                                           rig.drives.crowd),
    }
    obj = best.objective
    x = {name: float(v) for name, v in zip(problem.method.variables, sol.x)}
    if sol.method == "tvp":
        x["a_y1_m_s2"], x["a_z1_m_s2"] = tvp_accelerations(sol.x)
    return Plan(
        method=sol.method, feasible=sol.feasible, J=obj.J, J1=obj.J1, J2=obj.J2, J3=obj.J3,
        V_m3=obj.V_m3, fill_factor=obj.V_m3 / rig.limits.V_n_m3, t_f_s=t_f, E_per_kWh_m3=obj.J3,
        E_h_J=obj.E_h_J, E_c_J=obj.E_c_J, constraints=best.constraints.as_dict(),
        violated=sol.violated, evaluations=sol.evaluations, solve_time_s=sol.solve_time_s,
        history=sol.history_J, history_violation=sol.history_violation, x=x, start=start,
        surface=surface, surface_fit=fit, series=series,
        slack_rope_samples=int(np.count_nonzero(st.slack_rope)),
        singular_samples=int(np.count_nonzero(st.singular)), rig=rig,
        solver_message=sol.message, box=box, starts=starts,
    )
