"""`hil compare A.mcap B.mcap ... [--label NAME ...] [--rig FILE] [--out DIR]`: runs side by side.

A bench run against an FMU run, or PTP against TVP and LS on one pile: overlays the actual
speeds and forces (Fig. 16), prints the Table 5 columns (J when the planner recorded it, V,
fill factor, t_f, energy per volume) and each run's speed/force RMSE against the first run, and
writes compare.html, compare.json, fig16_overlay.png and junit.xml (each run against its own
plan and the limits). Exit 0 when every run meets its limits, 1 otherwise, 2 if a recording
cannot be read.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from hil.commands.report import limits_for
from logs.compare import compare_run, summarise_runs
from logs.reader import Recording, read_recording
from logs.report import REPORT_FIELDS, SUMMARY_HEAD, run_labels, summary_rows, write_compare_report
from planner.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("compare", help="overlay several recorded runs (Fig. 16) and tabulate them (Table 5)")
    p.add_argument("recordings", nargs="+", metavar="RUN.mcap")
    p.add_argument("--label", action="append", metavar="NAME", help="a label per run, in order (default: the planner when they differ, else the run's folder or file name)")
    p.add_argument("--rig", metavar="FILE", help="rig file whose [comparison] limits apply to every run")
    p.add_argument("--out", metavar="DIR", default="compare_report", help="output folder (default: %(default)s)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    # Read as `hil report` reads: columns spilled to disk, so several long runs side by side cost
    # the memory of one block each, not their columns.
    recs = []
    try:
        for p in args.recordings:
            recs.append(read_recording(p, fields=REPORT_FIELDS, spill=True))
        return _compare(recs, args)
    finally:
        for rec in recs:
            rec.close()


def _compare(recs: list[Recording], args) -> int:
    if args.label and len(args.label) != len(recs):
        raise UserError(f"{len(args.label)} --label given for {len(recs)} recordings")
    labels = args.label or run_labels(recs)
    comps = []
    for rec, lab in zip(recs, labels):
        limits, _ = limits_for(rec, args.rig)
        comps.append(dataclasses.replace(compare_run(rec, limits), label=lab))
    paths = write_compare_report(recs, Path(args.out), labels, comps)
    for rec in recs:
        print(rec.status_line())
    rows = summary_rows(summarise_runs(recs))  # the report below computed these too; they are cheap
    for row, lab in zip(rows, labels):
        row[0] = lab + (" (cut off)" if row[0].endswith("(cut off)") else "")
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(SUMMARY_HEAD)]
    print("  ".join(h.ljust(w) for h, w in zip(SUMMARY_HEAD, widths)))
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)))
    for lab, c in zip(labels, comps):
        failed = ", ".join(m.name for m in c.failures)
        print(f"{lab}: {'PASS' if c.passed else 'FAIL'}" + (f" ({failed})" if failed else ""))
    print(f"report: {paths['html']}")
    return 0 if all(c.passed for c in comps) else 1
