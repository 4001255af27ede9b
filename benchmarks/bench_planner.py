"""Planner benchmark: one objective evaluation, a full plan (PRS fit + COBYLA) on the sample pile,
and the Table 5 comparison of the three planners. Figures are measured in this run."""

from __future__ import annotations

import time

import numpy as np

PAPER_PLAN_S = 2.14  # Section 5.2: the whole optimisation, C++ on an i7-10700
PAPER_TABLE5 = {"ptp": (0.6114, 0.1452, 13.20, 0.1061), "tvp": (0.6581, 0.1245, 13.70, 0.1124),
                "ls": (0.6455, 0.1441, 12.06, 0.1058)}
PAPER_RIG = '[bounds]\npreset = "paper"\n'  # Table 3's box from one start, the paper's setup


def _stats(ts) -> tuple[float, float]:
    a = np.asarray(ts)
    return float(np.median(a)), float(np.percentile(a, 99))


def run(quick: bool = False) -> str:
    from hil.rig import load_rig, parse_rig
    from planner.cloud import load_sample_pile
    from planner.geometry import Geometry
    from planner.optimize import DigProblem
    from planner.plan import fit_points, plan_dig, prepare_pile, reach_m
    from planner.plan_figures import table5
    from planner.resistance import Section
    from planner.start import start_pose
    from planner.trajectory import initial_unit, make_method

    rig = load_rig()
    rig_db = parse_rig(PAPER_RIG, "paper preset")
    points = load_sample_pile()
    fit = fit_points(points, rig)
    geo = Geometry.from_structure(rig.structure)
    sec = Section.of(fit.surface, rig.dig.plane_x_m)
    pile = prepare_pile(points, rig)
    sp = start_pose(sec, geo, reach_m(rig), toe=pile.toe)
    lines = ["## Planner", ""]

    # one objective evaluation (model + objective + 13 constraints) per method
    lines += ["| one evaluation | samples | median (ms) | p99 (ms) |", "|---|---|---|---|"]
    n_eval = 300 if quick else 3000
    for name in ("ptp", "tvp", "ls"):
        m = make_method(name, rig.bounds, (sp.y_m, sp.z_m), geo.O)
        prob = DigProblem(m, (sp.y_m, sp.z_m), geo, sec, rig, ground=(pile.toe.y_m, pile.toe.z_m, pile.toe.ground_slope))
        u = initial_unit(m, (sp.y_m, sp.z_m), geo.O, reach_m(rig))
        for _ in range(20):
            prob.objective(u + 1e-9 * np.random.rand(len(u)))
        ts = []
        for i in range(n_eval):
            ui = u + 1e-7 * ((i % 7) - 3)  # a new point each time: no cache hit
            t0 = time.perf_counter()
            prob.objective(ui)
            ts.append(time.perf_counter() - t0)
        med, p99 = _stats(ts)
        lines.append(f"| {name.upper()} | {rig.optimizer.samples} | {med * 1e3:.3f} | {p99 * 1e3:.3f} |")
    # scipy's COBYLA itself (scipy >= 1.16 runs PRIMA's Python port): a trivial problem of the
    # same shape (5 variables, 13 + 10 constraints), per evaluation
    from scipy.optimize import minimize

    def f(u):
        return float(np.sum((u - 0.3) ** 2))

    def c(u):
        return np.concatenate((0.1 - 0.01 * u[0] * np.ones(13), u, 1.0 - u))

    per = []
    for _ in range(3 if quick else 10):
        t0 = time.perf_counter()
        res = minimize(f, np.full(5, 0.5), method="COBYLA", constraints=[{"type": "ineq", "fun": c}],
                       options={"maxiter": 300, "catol": 0.01, "rhobeg": 0.25})
        per.append((time.perf_counter() - t0) / res.nfev)
    med, p99 = _stats(per)
    lines += [f"| COBYLA's own cost per evaluation (trivial 5-variable problem, 23 constraints) | - | "
              f"{med * 1e3:.3f} | {p99 * 1e3:.3f} |", ""]

    # full plan: PRS fit of the sample pile at k = 6 + PTP optimisation (+ profile at the PLC cycle)
    reps = 3 if quick else 12
    rows = []
    for label, r in ((f"default rig (machine box, {rig.optimizer.starts} starts)", rig), ("paper preset (Table 3, one start)", rig_db)):
        fit_t, solve_t, total_t, evals = [], [], [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            f = prepare_pile(points, r)
            t1 = time.perf_counter()
            p = plan_dig(f, r, "ptp", check=False)
            _ = p.profile
            t2 = time.perf_counter()
            fit_t.append(t1 - t0)
            solve_t.append(t2 - t1)
            total_t.append(t2 - t0)
            evals.append(p.evaluations)
        med, p99 = _stats(total_t)
        rows.append(f"| {label} | {len(points)} | {np.median(fit_t):.3f} | {np.median(solve_t):.3f} | "
                    f"{med:.3f} | {p99:.3f} | {int(np.median(evals))} | {'yes' if p.feasible else 'no'} | "
                    f"{PAPER_PLAN_S / med:.1f}x |")
    lines += [f"Full plan on the sample pile (crop, fit k = 6, toe + PTP COBYLA + setpoint table), {reps} runs:", "",
              "| rig | points | fit median (s) | optimise median (s) | total median (s) | total p99 (s) | "
              "evaluations | feasible | vs paper's 2.14 s |",
              "|---|---|---|---|---|---|---|---|---|", *rows, ""]

    # Table 5 on the sample pile, both rigs
    for label, r in (("default rig", rig), ("paper preset", rig_db)):
        plans = [plan_dig(pile, r, m, check=False) for m in ("ptp", "tvp", "ls")]
        order = sorted(plans, key=lambda p: p.J)
        lines += [f"Table 5 on the sample pile, {label}:", "", table5(plans).rstrip(), "",
                  f"Ordering by J: {' < '.join(p.method.upper() for p in order)} "
                  f"(paper: PTP 0.6114 < LS 0.6455 < TVP 0.6581).", ""]
    return "\n".join(lines) + "\n"
