"""Plan a dig: pile surface -> start pose at the toe -> PTP (or TVP, LS) optimisation -> `Plan`.

`plan_dig` is what the command line, the HIL session and the benchmarks call. A plan carries the
optimum (J, J1-J3, V, fill factor, t_f, energy per volume), the 13 constraint values with their
limits, the solver report and convergence history (Fig. 11), the time series of the dig on a fine
grid (Fig. 12) and, as `plan.profile`, the setpoint table sampled at the PLC cycle.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from planner.constraints import DESCRIPTION, NAMES, SENSE
from planner.errors import UserError
from planner.export import crowd_speed_rpm, hoist_speed_rpm, to_profile
from planner.geometry import Geometry
from planner.optimize import DigProblem, Solution
from planner.profile import SetpointProfile
from planner.resistance import Section
from planner.start import StartPose, start_pose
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
            "history_J": [_finite(v) for v in self.history],
        }


def _finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def fit_points(points, rig, k: int | None = None, source: str = "point cloud"):
    """Crop a cloud to the rig's box and fit the PRS surface at order k (default rig.surface.default_k)."""
    from planner.cloud import crop_to_rig
    from planner.prs import fit_surface

    P = crop_to_rig(np.asarray(points, dtype=float), rig.surface, source)
    # k = 0 is a wrong order for fit_surface to refuse, not "use the default"
    k = rig.surface.default_k if k is None else int(k)
    return fit_surface(P, k, holdout_fraction=rig.surface.holdout_fraction, source=source)


def reach_m(rig) -> float:
    """Largest teeth distance from the crowd shaft: r_a + L_d."""
    return rig.limits.r_a_m + rig.structure.L_d_m


def plan_dig(surface_or_points, rig, method: str = "ptp", start_yz_m=None, k: int | None = None,
             *, check: bool = True, x0_unit=None, source: str = "point cloud") -> Plan:
    """Plan a dig with `method` ("ptp", "tvp" or "ls") on a Surface, or on a point cloud (N x 3,
    cropped and fitted at order k). The start is the toe of the pile unless `start_yz_m` (or rig
    dig.start = "fixed") fixes it; a fixed start away from the toe raises StartPoseError.

    With check (the default) an infeasible optimum raises PlanError naming the violated
    constraints; check=False returns it (feasible=False) for comparisons. `source` names the
    cloud in crop and fit errors (its file name)."""
    if method not in METHOD_NAMES:
        raise PlanError(f"unknown planning method {method!r}: use one of {', '.join(METHOD_NAMES)}")
    if isinstance(surface_or_points, Surface):
        surface, fit = surface_or_points, None
    else:
        fit = fit_points(surface_or_points, rig, k, source=source)
        surface = fit.surface
    geo = Geometry.from_structure(rig.structure)
    section = Section.of(surface, rig.dig.plane_x_m)
    fixed = start_yz_m
    if fixed is None and rig.dig.start == "fixed":
        fixed = (rig.dig.start_y_m, rig.dig.start_z_m)
    start = start_pose(section, geo, reach_m(rig), fixed, rig.dig.toe_tolerance_m)
    m = make_method(method, rig.bounds, (start.y_m, start.z_m), geo.O)
    problem = DigProblem(m, (start.y_m, start.z_m), geo, section, rig)
    if x0_unit is None:
        x0_unit = initial_unit(m, (start.y_m, start.z_m), geo.O, reach_m(rig))
    sol = problem.solve(x0_unit)
    plan = _make_plan(sol, problem, start, surface, fit, rig)
    if check and not plan.feasible:
        raise PlanError(
            f"{method.upper()} dig infeasible after {plan.evaluations} evaluations "
            f"(start y={start.y_m:.3f} m, z={start.z_m:.3f} m): "
            + sol.best.constraints.describe(plan.violated), plan)
    return plan


def _make_plan(sol: Solution, problem: DigProblem, start: StartPose, surface: Surface, fit, rig) -> Plan:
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
        solver_message=sol.message,
    )
