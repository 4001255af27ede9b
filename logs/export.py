"""A recording handed to the tools engineers use: MF4 (asammdf), Parquet (pyarrow), CSV.

    hil export out/run.mcap --to mf4 --out out/export      # run.mf4
    hil export out/run.mcap --to parquet --out out/export  # plan.parquet, feedback.parquet, ...
    hil export out/run.mcap --to csv --out out/export      # plan.csv, feedback.csv, ...

One table per channel (`/plan`, `/setpoint`, `/feedback`, `/timing`, `/events`), one row per
message, the columns as `logs.reader` gives them (nested `extra` flattened to `extra.NAME`).
Every table has the same time base: `time_s`, seconds since the run's first cycle (the first
`/setpoint` log time; the first message of any kind if there is none), and `log_time_ns`, the
MCAP log time (ns since the Unix epoch) the values came with, so an exported channel lines up
with its recording exactly.

- **MF4** (ASAM MDF 4.10): one channel group per channel (each its own master `time`, in s,
  relative to the file's start time = the first cycle's wall time), channel names qualified by
  the channel (`feedback.hoist_speed_rpm`: a name occurs once in the file, so tools find it
  without a group index), the unit from the name's suffix (`_rpm` -> rpm, `_N` -> N, `_mA` ->
  mA, ...), the run's metadata in the file comment. Events are string channels.
- **Parquet**: one file per channel, typed columns (int64 counters, float64 values with NaN
  for null, bool, string), `log_time_ns` as int64 and `timestamp` as a UTC timestamp[ns]; the
  run metadata and each column's unit in the schema's metadata.
- **CSV**: one file per channel for spreadsheets: a header row, `.` decimals, NaN as an empty
  cell, UTF-8.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from logs.reader import Recording, read_recording
from logs.schemas import TOPICS
from planner.errors import UserError

FORMATS = ("mf4", "parquet", "csv")

# Field-name suffix -> unit (longest first: `_m_s` before `_s`).
_UNITS = (
    ("_kWh_m3", "kWh/m^3"), ("_m_s", "m/s"), ("_rad_s", "rad/s"), ("_m3", "m^3"), ("_rpm", "rpm"),
    ("_mA", "mA"), ("_uA", "uA"), ("_kW", "kW"), ("_W", "W"), ("_J", "J"), ("_Nm", "N*m"), ("_N", "N"),
    ("_deg", "deg"), ("_rad", "rad"), ("_Pa", "Pa"), ("_kg", "kg"), ("_ns", "ns"), ("_s", "s"), ("_m", "m"),
)


class ExportError(UserError, OSError):
    """An export cannot be written (the message names the file) or the format is unknown."""


def unit_of(name: str) -> str:
    """The unit a column's name carries (`hoist_speed_rpm` -> rpm), "" when it carries none."""
    base = name.rsplit(".", 1)[-1]
    for suffix, unit in _UNITS:
        if base.endswith(suffix):
            return unit
    return ""


def _start_ns(rec: Recording) -> int:
    sp = rec.topics.get("/setpoint", {}).get("log_time_ns")
    if sp is not None and len(sp):
        return int(sp[0])
    firsts = [int(c["log_time_ns"][0]) for c in rec.topics.values() if len(c.get("log_time_ns", ()))]
    return min(firsts) if firsts else 0


def channel_tables(rec: Recording) -> dict[str, dict[str, np.ndarray]]:
    """{channel name without '/': {column: array}}, each with `time_s` and `log_time_ns` first."""
    start = _start_ns(rec)
    out = {}
    for topic in [*TOPICS, *sorted(set(rec.topics) - set(TOPICS))]:
        cols = rec.topics.get(topic)
        if not cols or not len(cols["log_time_ns"]):
            continue
        ns = cols["log_time_ns"]
        table = {"time_s": (ns - start) / 1e9, "log_time_ns": ns}
        table.update((k, v) for k, v in cols.items() if k != "log_time_ns")
        out[topic.strip("/").replace("/", "_")] = table
    return out


def export_recording(recording: str | Path | Recording, fmt: str, out_dir: str | Path) -> list[Path]:
    """Export a recording (a path, or one already read) to `out_dir` as `fmt` (mf4, parquet or
    csv); return the files written."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}: choose one of {', '.join(FORMATS)}")
    rec = recording if isinstance(recording, Recording) else read_recording(recording)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        return {"mf4": _mf4, "parquet": _parquet, "csv": _csv}[fmt](rec, out)
    except OSError as exc:
        if isinstance(exc, ExportError):
            raise
        raise ExportError(f"{exc.filename or out}: cannot write the export: {exc.strerror or exc}") from None


def _run_comment(rec: Recording) -> str:
    status = "cut off (crash or kill): " + rec.cut_reason if rec.truncated else "complete"
    return json.dumps({"recording": str(rec.path), "status": status, "run": rec.metadata}, sort_keys=True)


# -- CSV ---------------------------------------------------------------------------------------
def _cell(v) -> str:
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else repr(float(v))
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    return str(v)


def _csv(rec: Recording, out: Path) -> list[Path]:
    paths = []
    for name, table in channel_tables(rec).items():
        p = out / f"{name}.csv"
        cols = list(table)
        with p.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(cols)
            arrays = [table[c] for c in cols]
            w.writerows([_cell(a[i]) for a in arrays] for i in range(len(arrays[0])))
        paths.append(p)
    return paths


# -- Parquet -----------------------------------------------------------------------------------
def _parquet(rec: Recording, out: Path) -> list[Path]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    paths = []
    for name, table in channel_tables(rec).items():
        fields, arrays = [], []
        for col, values in table.items():
            if col == "log_time_ns":
                arr = pa.array(values.astype(np.int64), pa.int64())
                fields.append(pa.field(col, pa.int64()))
                arrays.append(arr)
                fields.append(pa.field("timestamp", pa.timestamp("ns", tz="UTC"),
                                       metadata={"description": "log time, UTC"}))
                arrays.append(pa.array(values.astype(np.int64), pa.timestamp("ns", tz="UTC")))
                continue
            if values.dtype == bool:
                typ = pa.bool_()
            elif values.dtype == object:
                typ = pa.string()
            elif col in _INTEGER_COLUMNS and np.all(np.isfinite(values)):
                typ = pa.int64()
                values = values.astype(np.int64)
            else:
                typ = pa.float64()
            unit = unit_of(col)
            fields.append(pa.field(col, typ, metadata={"unit": unit} if unit else None))
            arrays.append(pa.array(values, typ))
        schema = pa.schema(fields, metadata={"shovel_hil.run": _run_comment(rec), "shovel_hil.channel": "/" + name})
        p = out / f"{name}.parquet"
        pq.write_table(pa.Table.from_arrays(arrays, schema=schema), p)
        paths.append(p)
    return paths


# Counters and words that are integers in the recording's schemas.
_INTEGER_COLUMNS = {"cycle", "control_word", "heartbeat", "status_word", "fault_code", "heartbeat_echo",
                    "cycle_counter"}


# -- MF4 ---------------------------------------------------------------------------------------
def _mf4(rec: Recording, out: Path) -> list[Path]:
    import datetime

    from asammdf import MDF, Signal

    start = _start_ns(rec)
    mdf = MDF(version="4.10")
    try:
        mdf.header.start_time = datetime.datetime.fromtimestamp(start / 1e9, datetime.UTC)
        mdf.header.comment = _run_comment(rec)
        for name, table in channel_tables(rec).items():
            t = table["time_s"]
            sigs = []
            for col, values in table.items():
                if col == "time_s":
                    continue
                encoding = None
                if values.dtype == object:
                    samples = np.array([str(v).encode("utf-8") for v in values])
                    encoding = "utf-8"
                elif values.dtype == bool:
                    samples = values.astype(np.uint8)
                elif col == "log_time_ns":
                    samples = values.astype(np.int64)
                else:
                    samples = values.astype(np.float64)
                sigs.append(Signal(samples, t, name=f"{name}.{col}", unit=unit_of(col),
                                   comment=f"/{name} {col}", encoding=encoding))
            mdf.append(sigs, comment=f"/{name}: one sample per message", common_timebase=True)
        p = out / f"{Path(rec.path).stem}.mf4"
        written = Path(mdf.save(p, overwrite=True))
    finally:
        mdf.close()
    return [written]
