"""The main job end to end: plan -> link -> recording -> comparison, through the in-process FMU
link and through the emulated PLC over Modbus TCP; the demo; crashes of the runner and of the PLC."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from hil.commands.demo import free_port, start_emulated_plc, stop_process
from hil.runner import FINISHED, LINK_LOST
from hil.scenario import load_scenario
from hil.session import make_plan, run_session
from logs.reader import read_recording

HIL = [sys.executable, "-m", "hil"]


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """One PTP plan of the sample pile, shared by the runs below (plan.json + setpoints.csv)."""
    out = tmp_path_factory.mktemp("plan")
    return make_plan(load_scenario(None), out), out


def wait_for_cycles(mcap: Path, cycles: int, proc: subprocess.Popen, timeout_s: float = 90.0):
    """Poll the recording a running `hil run` writes until `cycles` cycles of /feedback are on
    disk (read back as a cut-off file); fails if the run ends first or the time runs out. A fixed
    sleep would race a run that takes longer to start on a loaded machine."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"hil run ended (exit {proc.returncode}) before {cycles} cycles were recorded"
        if mcap.exists() and mcap.stat().st_size > 0:
            try:
                rec = read_recording(mcap, fields={"/feedback": ("cycle",)})
            except Exception:  # noqa: BLE001 - the header may not be written yet
                rec = None
            if rec is not None and rec.count("/feedback") >= cycles:
                return rec
        time.sleep(0.05)
    pytest.fail(f"{mcap}: fewer than {cycles} cycles recorded within {timeout_s} s")


def short_scenario(planned_dir: Path, tmp_path: Path, **changes):
    """A scenario file that streams the planned setpoints.csv (with its plan.json)."""
    text = ["[scenario]", f'setpoints = "{planned_dir / "setpoints.csv"}"', "settle_s = 0.5"]
    for k, v in changes.items():
        text.append(f"{k} = {v!r}".replace("'", '"').replace("True", "true").replace("False", "false"))
    f = tmp_path / "scenario.toml"
    f.write_text("\n".join(text) + "\n")
    return f


def test_fast_run_through_the_fmu_link_tracks_the_plan(planned, tmp_path):
    plan_obj, plan_dir = planned
    scenario = replace(load_scenario(None), realtime=False)
    result = run_session(scenario, tmp_path, planned=plan_obj, progress=False)
    assert result.run.outcome == FINISHED, result.run.message
    rec = read_recording(result.recording)
    assert not rec.truncated
    # every row of the plan streamed, one feedback per cycle (the default dig is ~9 s: > 850 cycles)
    assert rec.count("/feedback") == result.run.cycles >= len(plan_obj.profile) > 500
    assert rec.count("/plan") == len(plan_obj.profile)
    assert {"rig.toml", "scenario.toml", "plan.json", "setpoints.csv"} <= set(rec.attachments)
    assert rec.attachments["setpoints.csv"] == (plan_dir / "setpoints.csv").read_bytes()  # the table streamed
    assert rec.metadata["link"] == "fmu:" and rec.metadata["rig_sha256"]
    comp = result.report["comparison"]
    failures = [m.name for m in comp.metrics if m.passed is False]
    assert comp.passed, failures
    assert result.exit_code == 0
    for key in ("html", "junit"):
        assert Path(result.report[key]).exists()


def test_cli_run_of_a_setpoint_table_exits_zero_and_says_where_files_went(planned, tmp_path):
    _, plan_dir = planned
    scen = short_scenario(plan_dir, tmp_path)
    out = tmp_path / "run"
    p = subprocess.run(HIL + ["run", str(scen), "--fast", "--out", str(out)], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "result: PASS" in p.stdout
    assert f"recording: {out / 'run.mcap'}" in p.stdout
    assert (out / "run.mcap").exists()


def test_run_through_the_emulated_plc_over_modbus_tcp(planned, tmp_path):
    plan_obj, _ = planned
    port = free_port()
    proc, log_file = start_emulated_plc(tmp_path, None, plan_obj.surface, plan_obj.start_yz_m, port)
    try:
        scenario = replace(load_scenario(None), link=f"modbus-tcp://127.0.0.1:{port}", realtime=True,
                           duration_s=3.0)
        result = run_session(scenario, tmp_path / "run", planned=plan_obj, progress=False)
    finally:
        stop_process(proc)
        log_file.close()
    assert proc.returncode == 0, (tmp_path / "emulated_plc.log").read_text()
    assert result.run.outcome == FINISHED, result.run.message
    rec = read_recording(result.recording)
    assert rec.metadata["link"].startswith("modbus-tcp://127.0.0.1:")
    fb = rec.feedback
    # The PLC answered every cycle, echoing our heartbeat and advancing its own cycle counter.
    assert len(fb["cycle"]) == result.run.cycles == 301
    assert fb["cycle_counter"][-1] > fb["cycle_counter"][0]
    assert fb["hoist_speed_rpm"].max() > 100.0  # the plant moved


def test_ctrl_c_while_the_emulated_plc_starts_stops_it(planned, tmp_path, monkeypatch):
    import hil.commands.demo as demo

    plan_obj, _ = planned
    started = []
    real_popen = subprocess.Popen

    def popen(*a, **k):
        started.append(real_popen(*a, **k))
        return started[-1]

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(demo.subprocess, "Popen", popen)
    monkeypatch.setattr(demo.socket, "create_connection", interrupted)
    try:
        with pytest.raises(KeyboardInterrupt):
            start_emulated_plc(tmp_path, None, plan_obj.surface, plan_obj.start_yz_m, free_port())
        assert len(started) == 1
        assert started[0].poll() is not None  # no emulated PLC left running behind the operator's back
    finally:
        for proc in started:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def test_killing_the_emulated_plc_mid_run_stops_within_three_cycles(planned, tmp_path):
    plan_obj, _ = planned
    port = free_port()
    proc, log_file = start_emulated_plc(tmp_path, None, plan_obj.surface, plan_obj.start_yz_m, port)
    out = tmp_path / "run"
    run = subprocess.Popen(HIL + ["run", "--link", f"modbus-tcp://127.0.0.1:{port}", "--out", str(out)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_cycles(out / "run.mcap", 100, run)  # the run is under way, however long it took to start
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        stdout, stderr = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        stop_process(proc)
        log_file.close()
    assert run.returncode == 3, stdout + stderr
    assert "link lost" in stdout
    rec = read_recording(out / "run.mcap")
    assert not rec.truncated  # the runner finished its recording
    kinds = [e["kind"] for e in rec.events]
    assert kinds.count("missed_cycle") == 3
    assert kinds[-1] == LINK_LOST


def test_a_run_killed_mid_way_leaves_a_readable_recording(planned, tmp_path):
    _, plan_dir = planned
    scen = short_scenario(plan_dir, tmp_path)
    out = tmp_path / "run"
    run = subprocess.Popen(HIL + ["run", str(scen), "--out", str(out)], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    mcap = out / "run.mcap"
    try:
        # Some seconds into the cycles (the recorder flushes about once a second), then kill.
        before = wait_for_cycles(mcap, 250, run)
        # A flush has just landed: kill most of a flush interval later, so the measured loss is
        # near the worst case rather than just after a flush.
        time.sleep(0.7)
        kill_ns = time.time_ns()
        os.kill(run.pid, signal.SIGKILL)
        run.wait(10)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == -signal.SIGKILL  # killed mid-run, not finished before the kill
    rec = read_recording(mcap)
    assert rec.truncated and not rec.damage
    assert rec.count("/feedback") >= before.count("/feedback")  # nothing on disk was lost
    # Loss: the wall time between the last recorded cycle and the kill (log time = the cycle's
    # wall clock). The recorder flushes once a second; the margin is the writer thread's
    # compression of the last chunk on a loaded machine.
    loss_s = (kill_ns - int(rec.feedback["log_time_ns"].max())) / 1e9
    print(f"SIGKILL lost {loss_s:.3f} s of recording")
    assert 0 <= loss_s <= 1.25, loss_s
    p = subprocess.run(HIL + ["report", str(mcap), "--out", str(tmp_path / "report")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 4, p.stdout + p.stderr  # cut off: its own exit code, whatever the metrics
    assert "cut off" in p.stdout.lower() and "Traceback" not in p.stderr
    assert "CUT OFF" in (tmp_path / "report" / "report.html").read_text()


def test_demo_runs_the_whole_loop(tmp_path):
    out = tmp_path / "demo"
    p = subprocess.run(HIL + ["demo", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert "serving Modbus TCP on 127.0.0.1:" in p.stdout, p.stdout + p.stderr
    for name in ("plan.json", "setpoints.csv", "run.mcap", "metrics.json", "report.html", "junit.xml"):
        assert (out / name).exists(), f"{name} missing; the demo said:\n{p.stdout[-3000:]}{p.stderr[-3000:]}"
    rec = read_recording(out / "run.mcap")
    assert rec.metadata["link"].startswith("modbus-tcp://127.0.0.1:") and not rec.truncated
    # The plant behind the emulated PLC is named by its hash, and the run announced is the run made.
    from fmu.build import ensure_fmu
    from hil.session import sha256_file

    assert rec.metadata["fmu_sha256"] == sha256_file(ensure_fmu())
    announced = float(re.search(r"running ([0-9.]+) s in real time", p.stdout).group(1))
    assert announced == pytest.approx(rec.feedback["t_s"][-1], abs=0.02)
    # Tracking, fill, energy, events and completeness must pass. The timing limits (lateness,
    # overruns) depend on what else the shared machine is doing: measured in benchmarks, so a
    # timing FAIL alone (exit 1) is accepted here, as long as it is reported as such.
    metrics = json.loads((out / "metrics.json").read_text())["metrics"]
    failed = {m["name"] for m in metrics if m["passed"] is False}
    assert not {n for n in failed if not n.startswith("timing.")}, failed
    assert p.returncode == (1 if failed else 0), p.stdout + p.stderr
    assert ("result: FAIL" if failed else "result: PASS") in p.stdout
