"""`hil report` keeps a recording's columns on disk and works on them a block at a time (bounded
memory for any length of run). Its metrics, verdicts and figure points must be those of the
whole columns in memory, across every block boundary."""

from __future__ import annotations

import json
import math
import tempfile
import time

import numpy as np
import pytest

from hil.cli import main as hil_main
from hil.commands.report import REPORT_FIELDS
from logs import columns, compare, interactive, plots
from logs.compare import compare_run
from logs.limits import Comparison
from logs.reader import read_recording
from logs.recorder import Recorder
from logs.synthetic import Response, record_synthetic_run, synthetic_profile

BLOCK = 997  # odd, so the blocks and the recorder's chunks end on different samples
LIMITS = Comparison(speed_rmse_pct_max=5.0, force_rmse_pct_max=8.0, speed_lag_s_max=0.3, fill_factor_error_max=0.05,
                    timing_p99_lateness_s_max=0.004, overruns_pct_max=0.5, energy_error_pct_max=10.0, error_events_max=0)


@pytest.fixture
def small_blocks(monkeypatch):
    monkeypatch.setattr(columns, "BLOCK", BLOCK)
    monkeypatch.setattr(columns, "SELECT_MAX", 300)  # exact percentiles narrow a histogram first


def _differences(whole, streamed) -> list[str]:
    """Metrics whose value or verdict differ between the two comparisons."""
    out = []
    assert [m.name for m in whole.metrics] == [m.name for m in streamed.metrics]
    for a, b in zip(whole.metrics, streamed.metrics):
        if (a.value is None) != (b.value is None) or a.passed != b.passed:
            out.append(f"{a.name}: {a.value} {a.status} / {b.value} {b.status}")
        elif a.value is not None and not math.isclose(a.value, b.value, rel_tol=1e-9, abs_tol=1e-9):
            out.append(f"{a.name}: {a.value} / {b.value}")
    return out


def _open_files_in(folder) -> int:
    """Files this process holds open in folder (spilled columns have no name there)."""
    import os

    links = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            links.append(os.readlink(f"/proc/self/fd/{fd}"))
        except OSError:  # the descriptor listdir itself used
            pass
    return sum(link.startswith(f"{folder}/") for link in links)


def test_streamed_report_equals_the_whole_columns_on_a_recorded_run(tmp_path, small_blocks, monkeypatch):
    spill = tmp_path / "spill"
    spill.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spill))
    profile = synthetic_profile(6.0, cycle_s=0.001)  # 6001 cycles: six blocks and a bit
    path = record_synthetic_run(tmp_path / "run.mcap", profile, Response(delay_cycles=3, late_cycles=(40, 997, 5000)),
                                events=((2.0, "error", "watchdog", "PLC watchdog tripped"),))
    whole_rec = read_recording(path)
    whole = compare_run(whole_rec, LIMITS)
    with read_recording(path, fields=REPORT_FIELDS, spill=True) as rec:
        assert isinstance(rec.feedback["hoist_speed_rpm"], columns.SpillColumn)
        streamed = compare_run(rec, LIMITS)
        assert _differences(whole, streamed) == []
        assert not whole.passed and whole.failures == streamed.failures  # the error event fails both
        assert np.isfinite(streamed["hoist_speed.lag_s"].value)
        # The figures' points: bucket min/max reduction to the same points, block by block.
        for name in ("hoist_speed_rpm", "crowd_force_N"):
            for got, want in zip(plots.thin(rec.feedback["t_s"], rec.feedback[name], 1000),
                                 plots.thin(whole_rec.feedback["t_s"], whole_rec.feedback[name], 1000)):
                np.testing.assert_array_equal(got, want)
            for got, want in zip(interactive.envelope(rec.plan["t_s"], rec.plan[name], 1000),
                                 interactive.envelope(whole_rec.plan["t_s"], whole_rec.plan[name], 1000)):
                np.testing.assert_array_equal(got, want)
        assert rec.spill.path == spill and _open_files_in(spill) >= 10
        assert not any(spill.iterdir())  # nameless files: nothing to leave behind
    assert _open_files_in(spill) == 0  # closing the recording frees them
    # Runs side by side (`hil compare`): the Table 5 columns and the RMSE against the first run.
    other = record_synthetic_run(tmp_path / "other.mcap", profile, Response(speed_gain=0.9, seed=5))
    want = compare.summarise_runs([whole_rec, read_recording(other)])
    with read_recording(path, fields=REPORT_FIELDS, spill=True) as a, \
            read_recording(other, fields=REPORT_FIELDS, spill=True) as b:
        got = compare.summarise_runs([a, b])
    for w, g in zip(want, got):
        assert g.rmse_vs_reference == pytest.approx(w.rmse_vs_reference, rel=1e-9)
        assert (g.V_m3, g.fill_factor, g.t_f_s) == (w.V_m3, w.fill_factor, w.t_f_s)
        assert g.energy_per_volume_kWh_m3 == pytest.approx(w.energy_per_volume_kWh_m3, rel=1e-9)
    assert got[1].rmse_vs_reference["hoist_speed_rpm"] > 10
    # The command end to end: the same metrics in metrics.json, the same exit code.
    assert hil_main(["report", str(path), "--rig", str(_rig(tmp_path)), "--out", str(tmp_path / "rep")]) == 1
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    want = {m.name: m.value for m in whole.metrics}
    for m in doc["metrics"]:
        assert m["value"] == pytest.approx(want[m["name"]], rel=1e-9, abs=1e-9), m["name"]


def _rig(tmp_path):
    rig = tmp_path / "limits.toml"
    rig.write_text("[comparison]\n" + "".join(f"{k} = {v}\n" for k, v in LIMITS.model_dump().items()))
    return rig


def _boundary_recording(path, n: int):
    """A run whose largest errors sit on the first sample of every block, with a last short block
    much noisier than the rest, and energies only from forces × speeds: a dropped or doubled
    boundary sample, or a block weighted by anything but its length, changes the figures."""
    cycle_s = 0.001
    profile = synthetic_profile((n - 1) * cycle_s, cycle_s=cycle_s)
    rng = np.random.default_rng(7)
    noise = rng.normal(0.0, 1.0, n)
    noise[(n // BLOCK) * BLOCK :] *= 30.0
    edge = np.arange(n) % BLOCK == 0
    hoist_rpm = profile["hoist_speed_rpm"] + noise + np.where(edge, 400.0, 0.0)
    hoist_N = profile["hoist_force_N"] + 20 * noise + np.where(edge, 3000.0, 0.0)
    crowd_rpm, crowd_N = profile["crowd_speed_rpm"] + noise, profile["crowd_force_N"] - 20 * noise
    start_ns = time.time_ns()
    with Recorder(path, {"planner": "boundary", "cycle_s": str(cycle_s)}) as rec:
        rec.plan(profile, start_ns)
        for i, t_s in enumerate(profile.time_s.tolist()):
            ns = start_ns + round(t_s * 1e9)
            rec.feedback(ns, cycle=i, t_s=t_s, hoist_speed_rpm=float(hoist_rpm[i]), crowd_speed_rpm=float(crowd_rpm[i]),
                         hoist_force_N=float(hoist_N[i]), crowd_force_N=float(crowd_N[i]),
                         extra={"rope_speed_m_s": float(hoist_rpm[i]) * 1e-3, "handle_speed_m_s": float(crowd_rpm[i]) * 1e-3})
            rec.timing(ns, cycle=i, scheduled_s=t_s, lateness_s=float(abs(noise[i])) * 1e-4, write_rtt_s=2e-4,
                       read_rtt_s=2e-4, work_s=5e-4, overrun=False)
    return path


def _drop_first_row_of_later_blocks(real):
    """The classic boundary bug: each block after the first loses its first row."""
    def pieces(*cols, size=None):
        for i, p in enumerate(real(*cols, size=size)):
            yield p if i == 0 else tuple(x[1:] for x in p)
    return pieces


def test_an_error_on_the_block_boundaries_shows_in_the_streamed_metrics(tmp_path, small_blocks, monkeypatch):
    n = 5 * BLOCK + 123
    path = _boundary_recording(tmp_path / "edge.mcap", n)
    whole_rec = read_recording(path)
    whole = compare_run(whole_rec, LIMITS)
    assert whole["hoist_speed.max_error"].value == pytest.approx(400.0, abs=10.0)  # the spikes on the edges
    with read_recording(path, fields=REPORT_FIELDS, spill=True) as rec:
        assert _differences(whole, compare_run(rec, LIMITS)) == []
        # The same check catches a streaming bug: drop each later block's first sample.
        monkeypatch.setattr(columns, "pieces", _drop_first_row_of_later_blocks(columns.pieces))
        monkeypatch.setattr(compare, "pieces", columns.pieces)
        broken = _differences(whole, compare_run(rec, LIMITS))
    assert any(d.startswith("hoist_speed.rmse:") for d in broken), broken
    assert any(d.startswith("energy.actual_J:") for d in broken), broken
    # Weighting each block's RMSE alike instead of by its samples is off by far more than the
    # tolerance on this run (its short last block is 30 times noisier).
    fb, plan = whole_rec.feedback, whole_rec.plan
    err = fb["crowd_speed_rpm"] - np.interp(fb["t_s"], plan["t_s"], plan["crowd_speed_rpm"])
    per_block = np.mean([np.sqrt(np.mean(err[i : i + BLOCK] ** 2)) for i in range(0, n, BLOCK)])
    assert not math.isclose(per_block, whole["crowd_speed.rmse"].value, rel_tol=0.1)


def test_streamed_signal_stats_of_a_shuffled_plan_with_gaps(small_blocks):
    """A plan out of time order and NaN in both columns: the streamed figures are still the whole
    columns' (the plan is sorted, non-finite samples dropped, as `align` does)."""
    rng = np.random.default_rng(3)
    t = np.arange(4000) * 0.001
    y = 500 * np.sin(2 * np.pi * t / 3) + 100
    actual = np.interp(t - 0.005, t, y) + rng.normal(0, 2, len(t))
    actual[rng.integers(0, len(t), 50)] = np.nan
    order = rng.permutation(len(t))
    t_plan, y_plan = t[order], y[order].copy()
    y_plan[rng.integers(0, len(t), 50)] = np.nan
    spill = columns.SpillDir()
    cols = [spill.column(name) for name in ("t_plan", "y_plan", "t", "actual")]
    for col, values in zip(cols, (t_plan, y_plan, t + 0.0005, actual)):
        col.extend(values)
    whole = compare.signal_stats(t_plan, y_plan, t + 0.0005, actual)
    streamed = compare.signal_stats(*cols)
    spill.close()
    assert streamed.samples == whole.samples and whole.lag_s == pytest.approx(0.0055, abs=5e-4)
    for name in ("rmse", "rmse_pct", "max_error", "lag_s", "r2"):
        assert getattr(streamed, name) == pytest.approx(getattr(whole, name), rel=1e-9, abs=1e-9), name


def test_a_full_temporary_disk_is_a_one_line_error_naming_the_file(tmp_path, monkeypatch, capsys):
    path = record_synthetic_run(tmp_path / "run.mcap", synthetic_profile(1.0))

    def full(fd, data, offset):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(columns.os, "pwrite", full)
    spills = tmp_path / "tmp"
    spills.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spills))
    assert hil_main(["report", str(path), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err and "TMPDIR" in err and str(spills) in err
    assert not any(spills.iterdir())  # and leaves no temporary files behind


def test_a_killed_report_leaves_no_spilled_files_behind(tmp_path):
    """The spilled columns are files with no name: a report killed mid-way (SIGKILL, the
    out-of-memory killer) leaves nothing in TMPDIR, where a named folder of files would stay."""
    import os
    import signal
    import subprocess
    import sys

    spills = tmp_path / "tmp"
    spills.mkdir()
    child = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time, numpy as np\n"
         "from logs.columns import SpillDir\n"
         "d = SpillDir()\n"
         "cols = [d.column(f'c{i}') for i in range(3)]\n"
         "for c in cols: c.extend(np.arange(1e5))\n"
         "assert cols[2][99999] == 99999.0\n"
         "print('spilled', flush=True)\n"
         "time.sleep(60)\n"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(spills)})
    try:
        assert child.stdout.readline().strip() == "spilled"
        # the child holds three open files of 800 kB in spills, and none of them has a name
        fds = [os.readlink(f"/proc/{child.pid}/fd/{fd}") for fd in os.listdir(f"/proc/{child.pid}/fd")]
        assert sum(str(spills) in f for f in fds) == 3
        assert not any(spills.iterdir())
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
        child.stdout.close()
    assert not any(spills.iterdir())


def test_spilled_columns_are_freed_by_close(tmp_path):
    spill = columns.SpillDir(tmp_path)
    col = spill.column("speed")
    col.extend(np.arange(10.0))
    assert col[3] == 3.0 and col[2:5].tolist() == [2.0, 3.0, 4.0]
    assert spill.bytes_on_disk() == 80  # ten float64 values, though the folder lists no file
    spill.close()
    assert spill.bytes_on_disk() == 0
    with pytest.raises(OSError):  # the descriptor is closed: the file is gone
        col[0:1]
