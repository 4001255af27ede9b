"""`hil faults [SUITE.toml] [--link URL] --out DIR [--only NAME]`: run a fault suite, one run and
one JUnit case per fault; exits 0 when every expected reaction came in time, 1 otherwise."""

from __future__ import annotations

import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("faults", help="inject each fault of a suite in a run of its own and check the reactions")
    p.add_argument("suite", nargs="?", metavar="SUITE",
                   help="a scenario with [[faults]] (default: the built-in suite against an emulated PLC)")
    p.add_argument("--link", metavar="URL",
                   help="override the suite's link (emulated-plc, fmu:, modbus-tcp://host:port)")
    p.add_argument("--out", metavar="DIR", default="out/faults", help="output folder (default: out/faults)")
    p.add_argument("--only", metavar="NAME", action="append", help="run only the fault of this name (repeatable)")
    p.add_argument("--fast", action="store_true", help="as fast as possible (fmu: only)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import logging

    from hil.faults import run_suite, verdict_line

    # Each case's alarms and stops are meant to happen and are in its run.mcap; on the terminal
    # the verdicts say what matters (-v shows the runs' log as well).
    quiet = [] if args.verbose else [logging.getLogger(n) for n in ("hil.runner", "plc_interface", "fmu")]
    levels = [lg.level for lg in quiet]
    out = Path(args.out)
    try:
        for lg in quiet:
            lg.setLevel(logging.CRITICAL)
        verdicts = run_suite(args.suite, out, link=args.link, realtime=False if args.fast else None,
                             progress=sys.stderr.isatty(), only=args.only)
    finally:
        for lg, level in zip(quiet, levels, strict=True):
            lg.setLevel(level)
    for v in verdicts:
        print(verdict_line(v))
    failed = sum(1 for v in verdicts if v.passed is False)
    na = sum(1 for v in verdicts if v.passed is None)
    print(f"faults: {len(verdicts) - failed - na} passed, {failed} failed, {na} not applicable to this link")
    print(f"junit: {out / 'junit.xml'}")
    print(f"results: {out / 'faults.json'}")
    return 1 if failed else 0
