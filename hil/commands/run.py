"""`hil run [SCENARIO] [--link URL] [--out DIR] [--fast] [--live [PORT]]`: one recorded, compared run."""

from __future__ import annotations

import contextlib
import signal
import sys
from pathlib import Path

from hil.scenario import load_scenario


def register(sub) -> None:
    p = sub.add_parser("run", help="run a scenario through a link, record it and compare planned against actual")
    p.add_argument("scenario", nargs="?", metavar="SCENARIO",
                   help="scenario TOML (default: the embedded scenario: sample pile, PTP, fmu:)")
    p.add_argument("--link", metavar="URL", help="override the scenario's link (fmu:, modbus-tcp://host:port, ...)")
    p.add_argument("--rig", metavar="FILE", help="override the scenario's rig file")
    p.add_argument("--out", metavar="DIR", default="out/run", help="output folder (default: out/run)")
    p.add_argument("--fast", action="store_true", help="as fast as possible (simulated plant only)")
    add_live_option(p)
    p.set_defaults(func=_run)


def add_live_option(p) -> None:
    p.add_argument("--live", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="stream the run to Foxglove as it happens: a WebSocket server on 127.0.0.1:PORT "
                        "(default port 8765; 0 picks a free one)")


@contextlib.contextmanager
def live_view(port: int | None):
    """A `logs.live.LiveView` on 127.0.0.1:port for the block (None: no live view)."""
    if port is None:
        yield None
        return
    from logs.live import LiveView

    with LiveView(port) as view:
        print(f"live view: {view.url} (Foxglove: Open connection -> Foxglove WebSocket; layout "
              "docs/foxglove-layout.json)", flush=True)
        yield view


class _Terminate(KeyboardInterrupt):
    """SIGTERM handled like Ctrl-C: the runner stops the drives safely and finishes the recording."""


def _on_sigterm(signum, frame):
    raise _Terminate()


def print_limited_metrics(comp, stream=None) -> None:
    """One PASS/FAIL/N/A line per metric of a `logs.compare.RunComparison` that has a limit
    (stream None: the current sys.stdout)."""
    for m in comp.metrics:
        if m.checked:
            note = f"  ({m.note})" if m.note else ""
            print(f"  {m.status:4}  {m.name:28} {m.value_text():>12} {m.unit:7} limit {m.limit_text()}{note}", file=stream)


def print_session(result, stream=None) -> None:
    # stream None: the sys.stdout of the call, not the one at import (a captured or replaced stdout).
    stream = stream if stream is not None else sys.stdout
    r = result.run
    t = r.timing_summary()
    print(f"run: {r.outcome} after {r.cycles} cycles: {r.message}", file=stream)
    print(f"timing: lateness p50 {t['lateness_p50_s'] * 1e3:.3f} ms, p99 {t['lateness_p99_s'] * 1e3:.3f} ms, "
          f"max {t['lateness_max_s'] * 1e3:.3f} ms, overruns {t['overruns']}", file=stream)
    comp = result.report.get("comparison")
    if comp is not None:
        print_limited_metrics(comp, stream)
    verdict = {None: "NOT COMPARED (run did not finish)", True: "PASS", False: "FAIL"}[result.passed]
    print(f"result: {verdict}", file=stream)
    print(f"recording: {result.recording}", file=stream)
    if result.plan_json:
        print(f"plan: {result.plan_json}", file=stream)
    for name, path in sorted((k, v) for k, v in result.report.items() if isinstance(v, (str, Path))):
        print(f"{name}: {path}", file=stream)


def _run(args) -> int:
    from hil.session import run_session

    scenario = load_scenario(args.scenario, link=args.link, realtime=False if args.fast else None,
                             rig_path=args.rig)
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        if scenario.faults or scenario.link == "emulated-plc":
            return _run_with_faults(scenario, Path(args.out))
        with live_view(args.live) as live:
            result = run_session(scenario, Path(args.out), live=live)
    finally:
        signal.signal(signal.SIGTERM, old)
    print_session(result)
    return result.exit_code


def _run_with_faults(scenario, out: Path) -> int:
    """A scenario with [[faults]]: all of them in this one run; the exit code is the reactions'
    verdict (a fault is meant to stop a run: the stop is the reaction, not the failure)."""
    from hil.faults import run_with_faults, verdict_line

    run = run_with_faults(scenario, list(scenario.faults), out, progress=sys.stderr.isatty())
    if run.session is not None:
        print_session(run.session)
    for v in run.verdicts:
        print(verdict_line(v))
    if not run.verdicts:
        return run.session.exit_code
    return 1 if any(v.passed is False for v in run.verdicts) else 0
