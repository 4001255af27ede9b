"""`hil export`: a recording as MF4 (read back with asammdf), Parquet (pyarrow) and CSV, values
and timestamps equal to the recording's, channel by channel."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from hil.cli import main as hil_main
from hil.scenario import load_scenario
from hil.session import run_session
from logs.export import channel_tables, export_recording, unit_of
from logs.reader import read_recording


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """A real closed-loop run through the FMU (fast), 3 s: every channel, extras, events."""
    out = tmp_path_factory.mktemp("run")
    scenario = replace(load_scenario(None), realtime=False, duration_s=3.0)
    return run_session(scenario, out, progress=False).recording


def _same(a: np.ndarray, b: np.ndarray, name: str) -> None:
    if a.dtype == object or b.dtype == object:
        assert [str(x) for x in a] == [str(x) for x in b], name
    else:
        np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float), err_msg=name)


def test_units_come_from_the_names():
    assert [unit_of(n) for n in ("hoist_speed_rpm", "extra.rope_speed_m_s", "crowd_force_N", "lateness_s",
                                 "hoist_setpoint_mA", "extra.volume_m3", "cycle", "extra.hoist_energy_J")] == [
        "rpm", "m/s", "N", "s", "mA", "m^3", "", "J"]


def test_parquet_round_trip_is_exact_and_typed(run_file, tmp_path):
    import pyarrow.parquet as pq

    rec = read_recording(run_file)
    paths = export_recording(run_file, "parquet", tmp_path)
    assert sorted(p.name for p in paths) == ["events.parquet", "feedback.parquet", "plan.parquet",
                                             "setpoint.parquet", "timing.parquet"]
    for name, table in channel_tables(rec).items():
        t = pq.read_table(tmp_path / f"{name}.parquet")
        for col, values in table.items():
            _same(t.column(col).to_numpy(zero_copy_only=False), values, f"{name}.{col}")
        assert t.schema.field("log_time_ns").type == "int64"
        assert str(t.schema.field("timestamp").type) == "timestamp[ns, tz=UTC]"
        np.testing.assert_array_equal(t.column("timestamp").cast("int64").to_numpy(), table["log_time_ns"])
    fb = pq.read_table(tmp_path / "feedback.parquet")
    assert fb.schema.field("cycle").type == "int64" and fb.schema.field("hoist_speed_rpm").type == "double"
    assert fb.schema.field("hoist_speed_rpm").metadata[b"unit"] == b"rpm"
    assert str(pq.read_table(tmp_path / "timing.parquet").schema.field("overrun").type) == "bool"
    run = json.loads(fb.schema.metadata[b"shovel_hil.run"])
    assert run["run"]["link"] == "fmu:" and run["status"] == "complete"


def test_mf4_round_trip_is_exact_with_units_and_time_base(run_file, tmp_path):
    from asammdf import MDF

    rec = read_recording(run_file)
    (path,) = export_recording(run_file, "mf4", tmp_path)
    assert path.name == "run.mf4"
    tables = channel_tables(rec)
    with MDF(path) as m:
        assert len(m.groups) == len(tables)
        for name, table in tables.items():
            for col, values in table.items():
                if col == "time_s":
                    continue
                s = m.get(f"{name}.{col}")  # every name once in the file: no group index needed
                np.testing.assert_allclose(s.timestamps, table["time_s"], rtol=0, atol=1e-12)
                if values.dtype == object:
                    assert [x.decode() for x in s.samples] == [str(v) for v in values]
                else:
                    _same(s.samples, values, f"{name}.{col}")
        assert m.get("feedback.hoist_speed_rpm").unit == "rpm"
        assert m.get("setpoint.hoist_setpoint_mA").unit == "mA"
        # The file's start time is the first cycle's wall time: time 0 of every group.
        start_ns = int(rec.topics["/setpoint"]["log_time_ns"][0])
        assert abs(m.header.start_time.timestamp() * 1e9 - start_ns) < 1e3


def test_csv_round_trip_for_spreadsheets(run_file, tmp_path):
    rec = read_recording(run_file)
    export_recording(run_file, "csv", tmp_path)
    for name, table in channel_tables(rec).items():
        with open(tmp_path / f"{name}.csv", newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        assert rows[0] == list(table)
        assert len(rows) - 1 == len(table["log_time_ns"])
        for j, col in enumerate(rows[0]):
            got = [r[j] for r in rows[1:]]
            want = table[col]
            if want.dtype == object:
                assert got == [str(v) for v in want], col
            elif want.dtype == bool:
                assert got == ["true" if v else "false" for v in want], col
            else:
                vals = np.array([float(x) if x else np.nan for x in got])
                np.testing.assert_array_equal(vals, want.astype(float), err_msg=f"{name}.{col}")


def test_hil_export_cli_prints_the_files_and_notes_a_cut_off_recording(run_file, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    data = run_file.read_bytes()
    # the last sixth cut off: the summary and the last chunks go, the feedback chunks before them
    # stay (the /plan record, with every start's history, is a large part of a 3 s run's file)
    cut.write_bytes(data[: len(data) * 5 // 6])
    assert hil_main(["export", str(cut), "--to", "parquet", "--out", str(tmp_path / "x")]) == 0
    cap = capsys.readouterr()
    assert "CUT OFF" in cap.err and str(tmp_path / "x" / "feedback.parquet") in cap.out
    assert hil_main(["export", str(tmp_path / "missing.mcap"), "--to", "csv"]) == 2
    err = capsys.readouterr().err
    assert "missing.mcap" in err and "Traceback" not in err
