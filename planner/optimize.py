"""COBYLA on the dig problem (Eq. 18): min J s.t. C_i <= 0, i = 1..13, within the method's box.

The search runs in the unit box (each variable mapped from its bounds) so one trust radius fits
all variables; the box itself enters as 2n inequality constraints, as COBYLA knows no bounds of
its own in Powell's formulation. Constraints are scaled by their limits (`constraints.py`), so
the tolerance 0.01 of Section 5.2 means 1 %. scipy's `maxiter` counts function evaluations.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from planner.constraints import ConstraintSet, constraint_values, limits_and_scales
from planner.dynamics import DigState, simulate
from planner.geometry import Geometry
from planner.objective import ObjectiveValue, evaluate_objective
from planner.resistance import Section
from planner.trajectory import Method, TeethPath

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Evaluation:
    x: np.ndarray
    path: TeethPath
    state: DigState
    objective: ObjectiveValue
    constraints: ConstraintSet


@dataclass(frozen=True)
class Solution:
    method: str
    x: np.ndarray
    best: Evaluation
    evaluations: int
    history_J: np.ndarray  # J at each evaluation, in order (Fig. 11)
    history_violation: np.ndarray  # largest scaled constraint violation at each evaluation
    solve_time_s: float
    feasible: bool
    violated: list[str]
    message: str


class DigProblem:
    """One dig: a method (its path family and box) on the shovel model and the pile section."""

    def __init__(self, method: Method, start_yz_m, geo: Geometry, section: Section | None, rig,
                 samples: int | None = None):
        self.method = method
        self.start = (float(start_yz_m[0]), float(start_yz_m[1]))
        self.geo = geo
        self.section = section
        self.rig = rig
        self.n = int(samples or rig.optimizer.samples)
        self.limits, self.scales = limits_and_scales(rig.limits)
        self.history_J: list[float] = []
        self.history_violation: list[float] = []
        self._last_u: bytes | None = None
        self._last: tuple[float, np.ndarray] | None = None

    def evaluate_x(self, x, n: int | None = None, *, rope_length: bool = True) -> Evaluation:
        """The full model at decision vector x (not recorded in the history)."""
        path = self.method.path(np.asarray(x, dtype=float), self.start, n or self.n)
        st = simulate(path.t_s, path.y_m, path.z_m, path.vy_m_s, path.vz_m_s, path.ay_m_s2,
                      path.az_m_s2, self.geo, self.section, self.rig.material,
                      rope_length=rope_length)
        obj = evaluate_objective(st, self.rig.limits.V_n_m3, self.rig.objective)
        cons = ConstraintSet(constraint_values(st, self.section,
                                               self.geo.dipper_bottom_offset_m),
                             self.limits, self.scales)
        return Evaluation(np.asarray(x, dtype=float), path, st, obj, cons)

    def _eval_unit(self, u) -> tuple[float, np.ndarray]:
        key = np.asarray(u, dtype=float).tobytes()
        if key == self._last_u and self._last is not None:
            return self._last
        ev = self.evaluate_x(self.method.decode(np.clip(u, 0.0, 1.0)), rope_length=False)
        g = ev.constraints.scaled
        J = float(ev.objective.J)
        if not np.isfinite(J) or not np.all(np.isfinite(g)):
            J, g = 1e3, np.where(np.isfinite(g), g, 1e3)
        self.history_J.append(J)
        self.history_violation.append(float(max(0.0, np.max(g))))
        self._last_u, self._last = key, (J, g)
        return self._last

    def objective(self, u) -> float:
        return self._eval_unit(u)[0]

    def ineq(self, u) -> np.ndarray:
        """COBYLA's c(u) >= 0 form: -C_i/scale_i, then the unit box u >= 0 and 1 - u >= 0."""
        g = self._eval_unit(u)[1]
        u = np.asarray(u, dtype=float)
        return np.concatenate((-g, u, 1.0 - u))

    def solve(self, x0_unit=None) -> Solution:
        opt = self.rig.optimizer
        u0 = self.method.x0_unit if x0_unit is None else np.asarray(x0_unit, dtype=float)
        t0 = time.perf_counter()
        res = minimize(self.objective, u0, method="COBYLA",
                       constraints=[{"type": "ineq", "fun": self.ineq}],
                       options={"maxiter": opt.max_evaluations, "catol": opt.constraint_tolerance,
                                "rhobeg": opt.rhobeg})
        solve_time = time.perf_counter() - t0
        u = np.clip(res.x, 0.0, 1.0)
        best = self.evaluate_x(self.method.decode(u))
        violated = best.constraints.violated(opt.constraint_tolerance)
        log.info("%s: %d evaluations, J=%.4f, violated=%s (%s)", self.method.name, res.nfev,
                 best.objective.J, violated, res.message)
        return Solution(self.method.name, best.x, best, int(len(self.history_J)),
                        np.asarray(self.history_J), np.asarray(self.history_violation),
                        solve_time, not violated, violated, str(res.message))
