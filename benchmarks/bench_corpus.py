"""Corpus benchmark: the default rig on generated piles it has never seen (planner.pile_gen).

For each pile: the full plan (crop + PRS fit + toe + machine box + multi-start + setpoint table) is
timed; a slow reference search, a dense multi-start (REF_STARTS COBYLA runs) over a generous box
(REF_BOX, the box the issue found digs with) from the same start pose, says whether a feasible
dig exists and its best J. A pile is plannable when the reference or the planner finds a feasible
dig. Reported against the targets: share of plannable piles planned feasibly, toe error, median /
p95 full plan time, median single-start time, J against the reference's best. A second pass
over a few piles measures whether running the starts in 2 processes pays on this machine.

Three corpora: the development corpus (seeds 0-31), on which the planner's multi-start was
chosen; a fresh one (seeds 100-131) that was not looked at while choosing it; and a third one
(seeds 200-231) that was not looked at while choosing COBYLA's constraint target
(planner.optimize.TARGET_SHARE) and TVP's screen step, with the development and fresh corpora
in view: a setting tuned to the seeds it was chosen on would show on the others. On each, the
trade-off of the number of starts against plan time and J (the same piles, fits and references;
only rig optimizer.starts differs).

The reference runs the planner's own COBYLA (planner.optimize.DigProblem, the same constraint
target and tolerance) from more starts over a wider box, so it differs from the planner in where
it searches and how long, not in what it counts as a feasible dig.
"""

from __future__ import annotations

import time

import numpy as np

PILES, PILES_QUICK = 32, 8
CORPORA = (("development", 0), ("fresh", 100), ("third", 200))  # (name, first seed)
TRADE_STARTS = (1, 6, 16, 24)  # rig optimizer.starts in the trade-off table
REF_STARTS, REF_STARTS_QUICK = 20, 8
REF_BOX = {"c_y6": (-40.0, 0.0), "c_z6": (0.0, 40.0), "p_y_tf_m": (0.3, 2.5), "p_z_tf_m": (0.5, 2.2),
           "t_f_s": (8.0, 30.0)}
PARALLEL_PILES = 4


def _reference(pile, plan, rig, starts: int):
    """Best feasible J (or None) of a dense multi-start over REF_BOX from the plan's start pose."""
    from planner.geometry import Geometry
    from planner.optimize import DigProblem, solve_multistart, start_points
    from planner.plan import reach_m
    from planner.resistance import Section
    from planner.search_box import SearchBox
    from planner.trajectory import initial_unit, make_method

    geo = Geometry.from_structure(rig.structure)
    section = Section.of(pile.surface, rig.dig.plane_x_m)
    yz = plan.start_yz_m
    box = SearchBox(**REF_BOX, preset="reference")
    m = make_method("ptp", rig.bounds, yz, geo.O, box)
    ground = (pile.toe.y_m, pile.toe.z_m, pile.toe.ground_slope)
    u = start_points(initial_unit(m, yz, geo.O, reach_m(rig)), starts, seed=99)
    _, sol, runs, _ = solve_multistart(lambda: DigProblem(m, yz, geo, section, rig, ground=ground), u)
    feas = [r.J for r in runs if r.feasible]
    return (min(feas) if feas else None), sum(r.evaluations for r in runs)


def _load() -> str:
    import os

    try:
        return f"{os.getloadavg()[0]:.1f}"
    except OSError:
        return "unknown"


def _with_starts(rig, starts: int):
    opt = rig.optimizer.model_copy(update={"starts": starts, "polish": min(rig.optimizer.polish, starts)})
    return rig.model_copy(update={"optimizer": opt})


def _trade_off(rows, piles, rig) -> list[str]:
    """The same piles planned with TRADE_STARTS starts: share within 2 % of the reference, median
    and worst J ratio, median CPU and wall time of the full plan (fit and toe included)."""
    from planner.plan import plan_dig

    out = []
    for starts in TRADE_STARTS:
        r2 = _with_starts(rig, starts)
        ratios, cpu, wall, feas = [], [], [], 0
        for row, pile in zip(rows, piles):
            t0, c0 = time.perf_counter(), time.process_time()
            plan = plan_dig(pile, r2, check=False)
            _ = plan.profile
            cpu.append(time.process_time() - c0 + row["c_prep"])
            wall.append(time.perf_counter() - t0 + row["t_prep"])
            feas += plan.feasible
            if plan.feasible and row["J_ref"] is not None:
                ratios.append(plan.J / row["J_ref"])
        ratios = np.array(ratios)
        out.append(f"| {starts}{' (default)' if starts == rig.optimizer.starts else ''} | {feas}/{len(piles)} | "
                   f"{np.mean(ratios <= 1.02):.0%} | {np.median(ratios):.4f} | {ratios.max():.4f} | "
                   f"{np.median(cpu):.3f} s | {np.median(wall):.3f} s |")
    return out


def run(quick: bool = False) -> str:
    from hil.rig import load_rig

    rig = load_rig()
    parts = []
    for name, first in (CORPORA[:1] if quick else CORPORA):
        parts.append(_corpus(rig, name, first, quick))
    return "## Pile corpus\n\n" + "\n".join(parts)


def _corpus(rig, name: str, first: int, quick: bool) -> str:
    from planner.pile_gen import generate_scan, pile_spec
    from planner.plan import plan_dig, prepare_pile

    n = PILES_QUICK if quick else PILES
    ref_starts = REF_STARTS_QUICK if quick else REF_STARTS
    rows, scans, piles = [], [], []
    for seed in range(first, first + n):
        scan = generate_scan(pile_spec(seed))
        scans.append(scan)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            pile = prepare_pile(scan.points, rig)
            t_prep, c_prep = time.perf_counter() - t0, time.process_time() - c0
            plan = plan_dig(pile, rig, check=False)
            _ = plan.profile
            err = None
        except Exception as exc:  # a refused pile (toe beyond reach, ...) is a row too
            pile, plan, err = None, None, f"{type(exc).__name__}: {exc}"
        t_full, c_full = time.perf_counter() - t0, time.process_time() - c0
        row = {"seed": seed, "face": scan.truth.face_deg, "toe": scan.truth.toe_y_m,
               "crest": scan.truth.crest_z_m, "t_full": t_full, "c_full": c_full, "error": err}
        if plan is not None:
            c0 = time.process_time()
            plan_dig(pile, rig, check=False, starts=1)  # one start (fit and toe already done)
            row["c_single"] = time.process_time() - c0
            J_ref, ref_evals = _reference(pile, plan, rig, ref_starts)
            row.update(toe_est=plan.start.toe.y_m, sigma=plan.start.toe.sigma_m,
                       toe_err=abs(plan.start.toe.y_m - scan.truth.toe_y_m), feasible=plan.feasible,
                       J=plan.J, fill=plan.fill_factor, J_ref=J_ref, ref_evals=ref_evals,
                       start_times=[s.solve_time_s for s in plan.starts], evals=plan.evaluations,
                       reason=plan.reasons[0] if plan.reasons else "", t_prep=t_prep, c_prep=c_prep)
            piles.append(pile)
        rows.append(row)

    planned = [r for r in rows if r["error"] is None]
    plannable = [r for r in planned if r["feasible"] or r["J_ref"] is not None]
    ok = [r for r in plannable if r["feasible"]]
    toe_err = np.array([r["toe_err"] for r in planned])
    t_full = np.array([r["t_full"] for r in rows])
    t_start = np.array([t for r in planned for t in r["start_times"]])
    c_full = np.array([r["c_full"] for r in rows])
    c_single = np.array([r["c_single"] for r in planned])
    both = [r for r in ok if r["J_ref"] is not None]
    ratio = np.array([r["J"] / r["J_ref"] for r in both])
    within_sigma = np.mean([r["toe_err"] <= 2 * r["sigma"] for r in planned]) if planned else float("nan")

    # parallel starts: the same piles with 1 and 2 worker processes, in this run
    par = []
    for scan in scans[:PARALLEL_PILES]:
        try:
            pile = prepare_pile(scan.points, rig)
        except Exception:
            continue
        for workers in (1, 2):
            r2 = rig.model_copy(update={"optimizer": rig.optimizer.model_copy(update={"workers": workers})})
            t0 = time.perf_counter()
            p = plan_dig(pile, r2, check=False)
            par.append((workers, time.perf_counter() - t0, p.J))
    t1 = [t for w, t, _ in par if w == 1]
    t2 = [t for w, t, _ in par if w == 2]
    same = all(abs(a[2] - b[2]) < 1e-12 for a, b in zip(par[0::2], par[1::2]))

    def pct(a, q):
        return float(np.percentile(a, q)) if len(a) else float("nan")

    lines = [f"### {name.capitalize()} corpus", "",
             f"{n} generated piles (seeds {first}-{first + n - 1}; faces {min(r['face'] for r in rows):.0f}-"
             f"{max(r['face'] for r in rows):.0f} deg, toes {min(r['toe'] for r in rows):.2f}-"
             f"{max(r['toe'] for r in rows):.2f} m, crests {min(r['crest'] for r in rows):.2f}-"
             f"{max(r['crest'] for r in rows):.2f} m, boulders, dust, ground tilt), default rig "
             f"({rig.optimizer.starts} starts, machine box). Reference: {ref_starts} COBYLA starts over "
             f"c6 +-40, p_y 0.3-2.5 m, p_z 0.5-2.2 m, t_f 8-30 s from the same start pose. Times are "
             "measured in this run on this 2-core machine, shared with other jobs (load average "
             f"{_load()}): wall clock, and this process's CPU time, which the other jobs inflate less.", "",
             "| figure | target | reached |", "|---|---|---|",
             f"| plannable piles planned feasibly | >= 95 % | {len(ok)}/{len(plannable)} = "
             f"{(len(ok) / len(plannable) if plannable else float('nan')):.0%} ({len(rows) - len(planned)} refused before "
             f"planning, {len(planned) - len(plannable)} unplannable by the reference too) |",
             f"| toe error, max (median) | <= 0.1 m | {toe_err.max():.3f} m ({np.median(toe_err):.3f} m); "
             f"within 2 sigma on {within_sigma:.0%} |",
             f"| full plan, median (p95), wall clock | <= 0.5 s | {np.median(t_full):.2f} s ({pct(t_full, 95):.2f} s) |",
             f"| full plan, median (p95), CPU time of this process | - | {np.median(c_full):.2f} s ({pct(c_full, 95):.2f} s) |",
             f"| single start, median (p95), wall clock | <= 0.1 s | {np.median(t_start):.3f} s ({pct(t_start, 95):.3f} s) |",
             f"| single start incl. box and setpoints, median (p95), CPU time | - | {np.median(c_single):.3f} s "
             f"({pct(c_single, 95):.3f} s) |",
             f"| J / reference best J, median (max) | within 2 % | {np.median(ratio):.4f} ({ratio.max():.4f}); "
             f"{np.mean(ratio <= 1.02):.0%} within 2 % ({len(both)} piles) |",
             f"| 2 worker processes vs 1 ({len(t1)} piles, median full plan) | - | {np.median(t1):.2f} s -> "
             f"{np.median(t2):.2f} s ({np.median(t1) / np.median(t2):.2f}x), same plans: {'yes' if same else 'NO'} |",
             "", f"Starts against time and J on the {len(planned)} planned piles (load average {_load()}; CPU "
             "and wall time of the full plan, fit and toe included):", "",
             "| starts | feasible | J within 2 % | J ratio, median | J ratio, max | plan, CPU (median) | "
             "plan, wall (median) |", "|---|---|---|---|---|---|---|",
             *_trade_off([r for r in rows if r["error"] is None], piles, rig),
             "", "| seed | face (deg) | toe (m) | toe found (m) | +- sigma | feasible | ref feasible | J | ref J | "
             "fill | plan (s) | note |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["error"] is not None:
            lines.append(f"| {r['seed']} | {r['face']:.0f} | {r['toe']:.3f} | - | - | refused | - | - | - | - | "
                         f"{r['t_full']:.2f} | {r['error'][:90]} |")
            continue
        jr = f"{r['J_ref']:.4f}" if r["J_ref"] is not None else "-"
        lines.append(f"| {r['seed']} | {r['face']:.0f} | {r['toe']:.3f} | {r['toe_est']:.3f} | {r['sigma']:.3f} | "
                     f"{'yes' if r['feasible'] else 'no'} | {'yes' if r['J_ref'] is not None else 'no'} | "
                     f"{r['J']:.4f} | {jr} | {r['fill']:.1%} | {r['t_full']:.2f} | {r['reason'][:90]} |")
    return "\n".join(lines) + "\n"
