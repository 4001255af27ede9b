"""A PLC that serves only the documented core map (holding 0-3, input 0-11), built with another
implementation (libmodbus, tests/data/core_plc.c): `hil link check` and a whole `hil run` work
against it with the default rig, no edit; the extras are probed once and their absence said once."""

from __future__ import annotations

import json

import pytest

from hil.cli import main
from hil.rig import load_rig
from logs.reader import read_recording
from plc_interface.link import open_link
from plc_interface.modbus_link import ModbusExceptionError, WrongUnitId

RIG = load_rig()


def test_link_check_against_a_core_map_plc_with_the_default_rig(core_plc, capsys):
    port = core_plc()
    assert main(["link", "check", f"modbus-tcp://127.0.0.1:{port}", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["status"] == ["ready", "stopped"] and report["extra"] == {}
    assert report["cycle_counter"] > 0 and report["hoist_force_N"] == 4000.0
    (notice,) = report["notices"]
    assert "input registers 12..23" in notice and "exception 2" in notice


def test_the_extras_probe_is_one_read_and_other_errors_still_fail_the_open(core_plc):
    port = core_plc()
    link = open_link(f"modbus-tcp://127.0.0.1:{port}", RIG)
    calls = []
    link.open()
    try:
        real = link.client.read_input_registers
        link.client.read_input_registers = lambda *a, **k: calls.append(a) or real(*a, **k)
        link.read()
        link.read()
    finally:
        link.close()
    assert calls == [(0,), (0,)]  # after the open: the core map only, one request per cycle
    with pytest.raises(WrongUnitId):  # exception 11 is not "extras absent"
        open_link(f"modbus-tcp://127.0.0.1:{port}?unit=5", RIG).open()
    wrong = load_rig().model_copy(update={"registers": RIG.registers.model_copy(update={"status_word": 30})})
    with pytest.raises(ModbusExceptionError, match="input registers 30..30: exception 2"):  # a core register missing
        open_link(f"modbus-tcp://127.0.0.1:{port}", wrong).open()


def test_a_whole_dig_runs_against_an_independent_core_map_plc(core_plc, tmp_path, capsys):
    port = core_plc()
    out = tmp_path / "run"
    code = main(["run", "--link", f"modbus-tcp://127.0.0.1:{port}", "--out", str(out)])
    text = capsys.readouterr().out
    assert "run: finished" in text, text
    # This PLC's plant is a first-order speed response with made-up forces: speeds follow, the
    # forces do not, so the comparison may fail (exit 1) but is made and reported.
    assert code in (0, 1)
    rec = read_recording(out / "run.mcap")
    notices = [e for e in rec.events if e.get("kind") == "link_notice"]
    assert len(notices) == 1 and "extras" in notices[0]["message"]
    metrics = {m["name"]: m for m in json.loads((out / "metrics.json").read_text())["metrics"]}
    assert metrics["hoist_speed.rmse_pct"]["passed"] is True  # the feedback moved with the setpoints
    assert metrics["fill_factor.error"]["value"] is None  # N/A: no volume from this PLC
    assert metrics["energy.actual_J"]["value"] > 0 and "speeds and forces" in metrics["energy.actual_J"]["note"]
    assert (out / "report.html").exists() and (out / "junit.xml").exists()


def test_a_core_map_plc_has_no_mode_bit_so_require_remote_refuses_it(core_plc, tmp_path, capsys):
    """The REMOTE bit is not part of the core map: without require_remote the dig above runs; with
    it a run on a PLC that does not report the bit is refused before anything is written."""
    from tests.test_runner import profile

    port = core_plc()
    fragment = tmp_path / "remote.toml"
    fragment.write_text("[supervision]\nrequire_remote = true\n")
    table = tmp_path / "setpoints.csv"
    profile(0.5).write_csv(table)  # a short table: nothing to plan
    scen = tmp_path / "scenario.toml"
    scen.write_text(f'[scenario]\nsetpoints = "{table}"\nlink = "modbus-tcp://127.0.0.1:{port}"\n')
    out = tmp_path / "run"
    code = main(["run", str(scen), "--rig", str(fragment), "--out", str(out)])
    assert code == 6, capsys.readouterr()
    rec = read_recording(out / "run.mcap")
    kinds = [e["kind"] for e in rec.events]
    assert "plc_mode" in kinds and "stop" not in kinds and rec.count("/setpoint") == 0
