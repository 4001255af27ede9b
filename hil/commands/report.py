"""`hil report RUN.mcap [--rig FILE] [--out DIR]`: planned against actual for one recorded run.

Writes the HTML report, the Fig. 14/15 figures, a timing histogram, junit.xml and metrics.json,
prints PASS/FAIL per limited metric and where the files went. Exit codes: 0 every limit met on an
intact recording; 1 a limit exceeded; 2 the recording cannot be read at all; 4 the recording is
cut off (no footer: a killed run, a full disk) or damaged (a chunk failed its checksum), whatever
the metrics say: the report is written, for what could be recovered.

The recording is read with the columns the report needs only (`REPORT_FIELDS`), kept on disk in
temporary files and read back a block at a time (`read_recording(..., spill=True)`): memory does
not grow with the run's length (an hour at 1 kHz reports in well under 500 MB,
benchmarks/bench_report.py), and the metrics are those of the whole columns.
Limits come from --rig, else from the rig file attached to the recording, else the default rig;
the [limits] of the scenario attached to the recording override them, as they did in the run.
"""

from __future__ import annotations

import logging
from pathlib import Path

from pydantic import ValidationError

from hil.commands.run import print_limited_metrics
from hil.rig import RigError, load_rig, parse_rig, read_toml
from logs.compare import compare_run
from logs.limits import Comparison
from logs.reader import Recording, read_recording
from logs.report import REPORT_FIELDS, write_report

log = logging.getLogger(__name__)

EXIT_PASS, EXIT_LIMIT, EXIT_UNREADABLE, EXIT_NOT_INTACT = 0, 1, 2, 4

def register(sub) -> None:
    p = sub.add_parser("report", help="report one recorded run: metrics, limits, figures, JUnit XML")
    p.add_argument("recording", metavar="RUN.mcap")
    p.add_argument("--rig", metavar="FILE", help="rig file whose [comparison] limits apply "
                   "(default: the rig attached to the recording, else the embedded rig)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: RUN_report beside the recording)")
    p.set_defaults(func=_run)


def _base_limits(rec: Recording, rig_path: str | None) -> tuple[Comparison, str]:
    if rig_path:
        rig = load_rig(rig_path)
        return rig.comparison, rig.source
    for name, data in rec.attachments.items():
        if name.endswith(".toml") and name.startswith("rig"):
            label = f"{rec.path}:{name}"
            try:
                return parse_rig(data.decode("utf-8"), label).comparison, label
            except (RigError, UnicodeDecodeError) as exc:
                log.warning("attached rig not usable, using the embedded default: %s", exc)
    rig = load_rig()
    return rig.comparison, rig.source


def limits_for(rec: Recording, rig_path: str | None) -> tuple[Comparison, str]:
    """(Comparison, where it came from): the rig's [comparison], overridden by the [limits] of
    the scenario attached to the recording (as the run itself applied them)."""
    limits, source = _base_limits(rec, rig_path)
    data = rec.attachments.get("scenario.toml")
    if data is None:
        return limits, source
    label = f"{rec.path}:scenario.toml"
    try:
        over = read_toml(data.decode("utf-8"), label).get("limits", {})
        if over:
            limits = Comparison.model_validate({**limits.model_dump(), **over})
            source += f" with the [limits] of {label}"
    except (UnicodeDecodeError, ValidationError, AttributeError, TypeError) as exc:
        raise RigError(f"{label}: [limits] not usable: {exc}") from None
    return limits, source


def _run(args) -> int:
    with read_recording(args.recording, fields=REPORT_FIELDS, spill=True) as rec:
        return _report(rec, args)


def _report(rec: Recording, args) -> int:
    limits, source = limits_for(rec, args.rig)
    comp = compare_run(rec, limits)
    out = Path(args.out) if args.out else rec.path.with_name(rec.path.stem + "_report")
    paths = write_report(rec, comp, out)
    print(rec.status_line())
    print(f"limits from {source}")
    print_limited_metrics(comp)
    print(f"{'PASS' if comp.passed else 'FAIL'}: {len(comp.failures)} of "
          f"{sum(m.checked for m in comp.metrics)} limits exceeded")
    print(f"report: {paths['html']}")
    print(f"junit:  {paths['junit']}")
    print(f"files in {out}")
    if not rec.intact:
        what = "cut off" if rec.truncated else "damaged"
        print(f"NOT A COMPLETE RECORDING ({what}): exit {EXIT_NOT_INTACT}; the metrics above cover what was recovered")
        return EXIT_NOT_INTACT
    return EXIT_PASS if comp.passed else EXIT_LIMIT
