"""COBYLA on the dig problem (Eq. 18): min J s.t. C_i <= 0, i = 1..13, within the method's box.

The search runs in the unit box (each variable mapped from its bounds) so one trust radius fits
all variables; the box itself enters as 2n inequality constraints, as COBYLA knows no bounds of
its own in Powell's formulation. Constraints are scaled by their limits (`constraints.py`), so
the tolerance 0.01 of Section 5.2 means 1 %. scipy's `maxiter` counts function evaluations.

COBYLA is given the problem a plan is judged by: a plan is feasible when no scaled C_i exceeds the
tolerance, so COBYLA's constraints are C_i / scale_i <= TARGET_SHARE * tolerance, not <= 0. Given
<= 0, COBYLA converges towards points that meet every limit exactly, and the plan was the best
point it happened to pass on the way within the tolerance: on piles where several constraints
meet at the optimum (fill at 80 %, the reversal speeds C8 and C9, the reach) J falls steeply
across that 1 % band (on a corpus pile from 2.14 at 0.71 % to 1.34 at 1.00 %), so J was the luck
of the iterates, not a property of the dig. The margin below the tolerance, 1 - TARGET_SHARE of
it, keeps COBYLA's converged point inside the tolerance where the constraints are smooth (PTP);
where its linear models miss a bend (TVP's switching times) it can converge up to a few tenths
of the tolerance beyond, and then runs again from there with a margin RETARGET_FACTOR times
wider (at most RETARGETS times, within the same evaluation budget).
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

XTOL_UNIT = 1e-3  # stop when COBYLA's steps in the unit box fall below this (J then moves < 1e-3)
TARGET_SHARE = 0.99  # [X] COBYLA aims at C_i / scale_i <= this share of the constraint tolerance
RETARGETS = 3  # [X] when COBYLA ends beyond the tolerance, run it again this many times at most ...
RETARGET_FACTOR = 4.0  # [X] ... each time with the margin below the tolerance this many times wider ...
RETARGET_RHOBEG = 0.05  # [X] ... from where it ended, with this trust radius (it is near)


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
                 samples: int | None = None, ground=None, xtol_unit: float = XTOL_UNIT,
                 retargets: int = RETARGETS):
        self.method = method
        self.xtol_unit = float(xtol_unit)
        self.retargets = int(retargets)  # 0 for a screen: it stops short of converging anyway
        self.ground = ground  # (y_toe, z_toe, slope) of the ground line for C1, or None (z = 0)
        self.start = (float(start_yz_m[0]), float(start_yz_m[1]))
        self.geo = geo
        self.section = section
        self.rig = rig
        self.n = int(samples or rig.optimizer.samples)
        self.limits, self.scales = limits_and_scales(rig.limits, rig.drives.crowd)
        self.history_J: list[float] = []
        self.history_violation: list[float] = []
        self._last_u: bytes | None = None
        self._last: tuple[float, np.ndarray] | None = None
        # the scaled constraint level COBYLA aims at: inside the tolerance a plan is judged by
        self.target = TARGET_SHARE * float(rig.optimizer.constraint_tolerance)

    def evaluate_x(self, x, n: int | None = None, *, rope_length: bool = True) -> Evaluation:
        """The full model at decision vector x (not recorded in the history)."""
        path = self.method.path(np.asarray(x, dtype=float), self.start, n or self.n)
        st = simulate(path.t_s, path.y_m, path.z_m, path.vy_m_s, path.vz_m_s, path.ay_m_s2,
                      path.az_m_s2, self.geo, self.section, self.rig.material,
                      rope_length=rope_length)
        obj = evaluate_objective(st, self.rig.limits.V_n_m3, self.rig.objective)
        cons = ConstraintSet(constraint_values(st, self.section,
                                               self.geo.dipper_bottom_offset_m, self.ground,
                                               self.rig.drives.crowd),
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
        """COBYLA's c(u) >= 0 form: target - C_i/scale_i, then the unit box u >= 0 and 1 - u >= 0."""
        g = self._eval_unit(u)[1]
        u = np.asarray(u, dtype=float)
        return np.concatenate((self.target - g, u, 1.0 - u))

    def solve(self, x0_unit=None) -> Solution:
        opt = self.rig.optimizer
        u0 = self.method.x0_unit if x0_unit is None else np.asarray(x0_unit, dtype=float)
        t0 = time.perf_counter()
        if opt.backend == "nlopt":
            u, message = self._solve_nlopt(u0)
        else:
            res = minimize(self.objective, u0, method="COBYLA",
                           constraints=[{"type": "ineq", "fun": self.ineq}],
                           # catol on top of the target: together the tolerance a plan is judged by
                           options={"maxiter": opt.max_evaluations,
                                    "catol": opt.constraint_tolerance - self.target,
                                    "rhobeg": opt.rhobeg})
            u, message = np.clip(res.x, 0.0, 1.0), str(res.message)
        solve_time = time.perf_counter() - t0
        best = self.evaluate_x(self.method.decode(u))
        violated = best.constraints.violated(opt.constraint_tolerance)
        log.info("%s: %d evaluations, J=%.4f, violated=%s (%s)", self.method.name,
                 len(self.history_J), best.objective.J, violated, message)
        return Solution(self.method.name, best.x, best, int(len(self.history_J)),
                        np.asarray(self.history_J), np.asarray(self.history_violation),
                        solve_time, not violated, violated, message)

    def _solve_nlopt(self, u0) -> tuple[np.ndarray, str]:
        """NLopt's COBYLA (Powell's algorithm in C, the bounds handled natively): the same method
        as scipy's, whose pure-Python port (scipy >= 1.16) spends 90 % of a plan in its own
        trust-region algebra. Returns the best point it evaluated: the feasible one of least J,
        else the one of least violation (NLopt's final point is not always the best)."""
        import nlopt

        opt = self.rig.optimizer
        n = u0.size
        o = nlopt.opt(nlopt.LN_COBYLA, n)
        o.set_lower_bounds(np.zeros(n))
        o.set_upper_bounds(np.ones(n))
        best = {"key": (2, np.inf), "u": np.clip(u0, 0.0, 1.0)}

        def track(u):
            J, g = self._eval_unit(u)
            viol = float(max(0.0, np.max(g)))
            key = (0, J) if viol <= opt.constraint_tolerance else (1, viol)
            if key < best["key"]:
                best["key"], best["u"] = key, np.array(u, dtype=float)
            return J, g

        o.set_min_objective(lambda u, grad: track(u)[0])
        o.set_xtol_abs(np.full(n, self.xtol_unit))
        tol = opt.constraint_tolerance
        margin = tol - self.target
        u_start, step, message, again = np.clip(u0, 0.0, 1.0), opt.rhobeg, "", 0
        for rounds in range(1 + self.retargets):
            target = tol - margin
            o.remove_inequality_constraints()
            o.add_inequality_mconstraint(
                lambda result, u, grad, target=target: result.__setitem__(slice(None), track(u)[1] - target),
                np.full(len(self.limits), margin))
            left = opt.max_evaluations - len(self.history_J)
            if rounds and left < 2 * n + 2:  # a run again needs its first simplex (n + 1) and some steps
                break
            again += bool(rounds)
            o.set_maxeval(left)
            o.set_initial_step(np.full(n, step))
            try:
                u_end = o.optimize(u_start)
                message = {nlopt.MAXEVAL_REACHED: "evaluation budget reached", nlopt.XTOL_REACHED:
                           "step below xtol", nlopt.FTOL_REACHED: "objective change below ftol"}.get(
                               o.last_optimize_result(), f"nlopt result {o.last_optimize_result()}")
            except nlopt.RoundoffLimited:
                message = "round-off limited"
                break
            g_end = self._eval_unit(u_end)[1]
            if not np.max(g_end) > tol or o.last_optimize_result() == nlopt.MAXEVAL_REACHED:
                break
            # COBYLA converged just beyond the tolerance (its linear models miss where the
            # constraints bend, e.g. TVP's switching times): aim lower, from where it ended
            margin *= RETARGET_FACTOR
            u_start, step = np.clip(u_end, 0.0, 1.0), RETARGET_RHOBEG
        if again:
            message += f" (run again {again}x with a wider margin below the tolerance)"
        return best["u"], message


# --- several starts ------------------------------------------------------------------------------


@dataclass(frozen=True)
class StartResult:
    """One COBYLA run of a multi-start: where it began and what it found."""

    u0: np.ndarray  # start point in the unit box
    x: np.ndarray  # its optimum (decision vector)
    J: float
    fill_factor: float
    feasible: bool
    violation: float  # largest scaled constraint violation at its optimum (0 when feasible)
    evaluations: int
    solve_time_s: float
    stage: str = "search"  # "search" (a start, possibly on the coarse grid) or "polish"


def start_points(x0_unit, n: int, seed: int) -> np.ndarray:
    """n start points in the unit box: x0_unit first, then the first n - 1 points of a scrambled
    Halton sequence (seeded): they spread evenly over the box, the same seed gives the same
    starts, and the starts of n are those of n - 1 and one more (more starts never lose a plan)."""
    from scipy.stats import qmc

    x0 = np.clip(np.asarray(x0_unit, dtype=float), 0.0, 1.0)
    if n <= 1:
        return x0[None, :]
    seq = qmc.Halton(d=x0.size, scramble=True, seed=np.random.default_rng([0xD16, int(seed)]))
    return np.vstack([x0, seq.random(n - 1)])


_WORKER_PROBLEM = None  # the problem factory a forked worker process inherits


def _run_start(factory, u0):
    problem = factory()
    sol = problem.solve(u0)
    return problem, sol


def _worker_start(u0):
    problem, sol = _run_start(_WORKER_PROBLEM, u0)
    return sol.x, sol.evaluations, sol.history_J, sol.history_violation, sol.solve_time_s, sol.message


def solve_multistart(factory, starts_unit: np.ndarray, workers: int = 1):
    """COBYLA from each start (a fresh problem from `factory()` each, so histories do not mix);
    returns (best problem, best Solution, [StartResult], [Solution] of every start in order). The best is the feasible start of least
    J, or, if none is feasible, the start of least violation. workers > 1 runs the starts in
    forked processes (the platform must have fork); the result is the same either way."""
    results = []
    if workers > 1 and len(starts_unit) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        global _WORKER_PROBLEM
        _WORKER_PROBLEM = factory
        try:
            with ProcessPoolExecutor(min(workers, len(starts_unit)), mp_context=mp.get_context("fork")) as ex:
                raw = list(ex.map(_worker_start, list(starts_unit)))
        finally:
            _WORKER_PROBLEM = None
        for u0, (x, nfev, hj, hv, t, msg) in zip(starts_unit, raw):
            problem = factory()
            best = problem.evaluate_x(x)
            tol = problem.rig.optimizer.constraint_tolerance
            violated = best.constraints.violated(tol)
            sol = Solution(problem.method.name, best.x, best, int(nfev), np.asarray(hj), np.asarray(hv),
                           float(t), not violated, violated, msg)
            results.append((u0, problem, sol))
    else:
        for u0 in starts_unit:
            problem, sol = _run_start(factory, u0)
            results.append((u0, problem, sol))
    summary = []
    for u0, problem, sol in results:
        g = sol.best.constraints.scaled
        summary.append(StartResult(np.asarray(u0), sol.x, float(sol.best.objective.J),
                                   float(sol.best.objective.V_m3 / problem.rig.limits.V_n_m3),
                                   sol.feasible, float(max(0.0, np.nanmax(g))) if np.all(np.isfinite(g)) else float("inf"),
                                   sol.evaluations, sol.solve_time_s))

    def rank(i):
        s = summary[i]
        return (0, s.J, i) if s.feasible else (1, s.violation, i)

    i_best = min(range(len(results)), key=rank)
    _, problem, sol = results[i_best]
    return problem, sol, summary, [r[2] for r in results]
