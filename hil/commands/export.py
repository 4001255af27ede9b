"""`hil export RUN.mcap --to mf4|parquet|csv [--out DIR]`: a recording for other tools.

MF4 (asammdf; automotive measurement tools), Parquet (pyarrow; pandas, polars, DuckDB, Spark)
or CSV (spreadsheets): one table per channel with the recording's time base (`time_s` since the
first cycle and the MCAP `log_time_ns`), units from the names. Prints each file written. Exit 0,
2 when the recording cannot be read or the export cannot be written. A cut-off recording is
exported as far as it goes (and says so).
"""

from __future__ import annotations

import sys
from pathlib import Path

from logs.export import FORMATS, export_recording
from logs.reader import read_recording


def register(sub) -> None:
    p = sub.add_parser("export", help="export a recording to MF4, Parquet or CSV")
    p.add_argument("recording", metavar="RUN.mcap")
    p.add_argument("--to", required=True, choices=FORMATS, help="format: mf4 (ASAM MDF 4.10), parquet or csv")
    p.add_argument("--out", metavar="DIR", help="output folder (default: RUN_export beside the recording)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    rec_path = Path(args.recording)
    out = Path(args.out) if args.out else rec_path.with_name(rec_path.stem + "_export")
    rec = read_recording(rec_path)
    if rec.truncated:
        print(f"hil export: note: {rec.status_line()}", file=sys.stderr)
    for p in export_recording(rec, args.to, out):
        print(p)
    return 0
