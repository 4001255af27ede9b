"""`hil identify RUN.mcap [RUN.mcap ...] [--params NAMES] --out FILE.toml [--rig FILE]`: fit plant
parameters to recorded runs and write them as a rig fragment (docs/identify.md)."""

from __future__ import annotations

import math
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("identify", help="fit plant parameters (loop bandwidths, inertias, K1, psi, ...) to recorded "
                       "runs and write them as a rig fragment for --rig")
    p.add_argument("recordings", nargs="+", metavar="RUN.mcap", help="recordings of runs (hil run / hil demo)")
    p.add_argument("--params", metavar="NAMES",
                   help="comma-separated rig keys or FMU parameter names to fit (default: both speed-loop "
                   "bandwidths, material.K1_Pa, material.psi); an unknown name lists the valid ones")
    p.add_argument("--out", metavar="FILE.toml", required=True, help="rig fragment to write")
    p.add_argument("--rig", metavar="FILE", help="starting rig (default: the rig the first recording was made with)")
    p.add_argument("--signals", metavar="NAMES",
                   help="comma-separated recorded signals to fit (default: hoist/crowd speed and force; e.g. "
                   "add hoist_torque_Nm,crowd_torque_Nm where the recording has them)")
    p.add_argument("--delay-cycles", type=int, metavar="N",
                   help="cycles the setpoints reach the plant late (default: 0 for a lock-step fmu: run, else "
                   "chosen per recording in 0-3)")
    p.add_argument("--max-evaluations", type=int, default=400, metavar="N", help="budget of plant runs for the fit, about (parameters + 1) a step (default 400)")
    p.set_defaults(func=_identify)


def _num(x: float) -> str:
    return f"{x:.4g}"


def print_result(res, stream=None) -> None:
    """The estimates with their intervals, the warnings and the tracking error before and after."""
    stream = stream or sys.stdout
    w = max(len(e.key) for e in res.estimates)
    print(f"{'parameter':{w}}  {'start':>10}  {'identified':>10}  {'95 % confidence interval':>26}", file=stream)
    for e in res.estimates:
        if not math.isfinite(e.rel_sigma) or e.ci_rel > 10.0:
            ci = "unbounded (not determined)"
        else:
            ci = f"{_num(e.ci_low)} .. {_num(e.ci_high)} (+-{100 * e.ci_rel:.1f} %)"
        print(f"{e.key:{w}}  {_num(e.start):>10}  {_num(e.value):>10}  {ci:>26}", file=stream)
    print(f"intervals: cov = s^2 (J^T J)^-1 of ln(value) at the solution, s^2 = SSR/(m - p) inflated by "
          f"(1 + rho)/(1 - rho) for the residuals' lag-1 autocorrelation rho = {res.autocorrelation:.2f}", file=stream)
    for warning in res.warnings:
        print(f"WARNING: {warning}", file=stream)
    print("tracking error (RMSE, % of the recorded peak):", file=stream)
    for b, a in zip(res.before, res.after):
        print(f"  {b.signal:18} before {_num(b.rmse):>8} ({b.nrmse_pct:5.2f} %)   after {_num(a.rmse):>8} "
              f"({a.nrmse_pct:5.2f} %)", file=stream)
    delays = ", ".join(f"{p.name} {d}" for p, d in zip(res.recordings, res.delays))
    print(f"alignment: setpoints replayed late by (cycles) {delays}; plant steps from the PLC's cycle counter",
          file=stream)
    print(f"fit: {res.evaluations} plant runs in {res.time_s:.1f} s; {res.message}", file=stream)


def _identify(args) -> int:
    from hil.identify import DEFAULT_SIGNALS, IdentifyError, identify
    from hil.rig import load_rig

    rig = load_rig(args.rig) if args.rig else None
    params = [n.strip() for n in args.params.split(",") if n.strip()] if args.params else None
    signals = [n.strip() for n in args.signals.split(",") if n.strip()] if args.signals else DEFAULT_SIGNALS
    if args.delay_cycles is not None and not 0 <= args.delay_cycles <= 100:
        raise IdentifyError(f"--delay-cycles {args.delay_cycles}: must lie in 0..100")
    res = identify(args.recordings, rig, params, signals=signals, max_evaluations=args.max_evaluations,
                   delay_cycles=args.delay_cycles)
    print(f"identify: {len(res.recordings)} recording(s), starting rig {res.rig.source}", file=sys.stdout)
    print_result(res)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(res.fragment(), encoding="utf-8")
    load_rig(out)  # the fragment must be a rig file `--rig` accepts (RigError names the key otherwise)
    print(f"rig fragment: {out} (use it with --rig {out})")
    return 0
