"""Fault injection: the built-in suite passes against the emulated PLC, each of its cases fails
when the reaction it checks is taken out of the code, the faults format refuses what it cannot
inject, and the `hil faults` command writes one JUnit case per fault."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

import hil.runner as runner_mod
from hil.faults import EMULATED, FaultError, builtin_suite_path, parse_faults, run_suite
from hil.supervision import Supervisor
from plc_interface.plc_logic import FaultCode, PlcLogic


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """The suite's dig, planned once for every run here."""
    from hil.scenario import load_scenario
    from hil.session import make_plan

    return make_plan(load_scenario(builtin_suite_path()), tmp_path_factory.mktemp("suite-plan"))


def suite_names() -> list[str]:
    from hil.scenario import load_scenario

    return [f.label for f in load_scenario(builtin_suite_path()).faults]


def test_the_builtin_suite_passes_against_the_emulated_plc(tmp_path, planned):
    verdicts = run_suite(None, tmp_path, planned=planned)
    failed = [v.fault.label for v in verdicts if v.passed is not True]
    if failed:
        # The runs are real time with the PLC in this process: on a starved machine a case can
        # stop on the machine (PLC counter frozen, watchdog) rather than on its fault. A missing
        # reaction fails again; a starved run once does not.
        again = run_suite(None, tmp_path / "again", planned=planned, only=failed)
        still = [(v.fault.label, v.message) for v in again if v.passed is not True]
        assert not still, still
    assert len(verdicts) == len(suite_names()) >= 22
    kinds = {v.fault.kind for v in verdicts}
    assert {"offset", "gain", "stuck", "noise", "dropout", "wire_break", "latency", "jitter", "drop", "exception",
            "corrupt", "disconnect", "plc_stop", "heartbeat_lost", "plc_local", "frozen_encoder", "brake", "resistance_spike",
            "motor_stall"} <= kinds
    assert {v.fault.expect for v in verdicts} == {"alarm", "fault_code", "watchdog_trip", "safe_stop",
                                                  "setpoints_zero"}
    suite = ET.parse(tmp_path / "junit.xml").getroot()
    # the first pass's junit.xml says what that pass saw (a case re-run above is one of its failures)
    assert suite.get("tests") == str(len(verdicts)) and suite.get("failures") == str(len(failed))
    assert [c.get("name") for c in suite.iter("testcase")] == suite_names()
    # Every case recorded its run, with the injection on /events.
    from logs.reader import read_recording

    rec = read_recording(next(tmp_path.glob("08-*")) / "run.mcap")
    assert "fault_injected" in [e["kind"] for e in rec.events]


def _no_tracking(monkeypatch):
    monkeypatch.setattr(Supervisor, "_tracking", lambda self, *a: None)


def _no_watchdog(monkeypatch):
    monkeypatch.setattr(PlcLogic, "_watchdog", lambda self, *a: None)


def _no_ne43(monkeypatch):
    monkeypatch.setattr(PlcLogic, "_analog_fault", lambda self, *a: FaultCode.NONE)


def _no_stall_protection(monkeypatch):
    monkeypatch.setattr(PlcLogic, "_stall", lambda self, *a: FaultCode.NONE)


def _no_second_writer_checks(monkeypatch):
    monkeypatch.setattr(Supervisor, "readback", lambda self, *a: None)
    monkeypatch.setattr(Supervisor, "_plc_state", lambda self, *a: None)


def _no_plc_mode_check(monkeypatch):
    monkeypatch.setattr(Supervisor, "_plc_mode", lambda self, *a: None)


def _no_lateness_budget(monkeypatch):
    monkeypatch.setattr(Supervisor, "lateness", lambda self, *a: None)


def _no_overrun_alarm(monkeypatch):
    monkeypatch.setattr(Supervisor, "_overrun", lambda self, *a: None)


def _no_missed_cycle_event(monkeypatch):
    event = runner_mod.Runner._event
    monkeypatch.setattr(runner_mod.Runner, "_event",
                        lambda self, kind, *a, **k: None if kind == "missed_cycle" else event(self, kind, *a, **k))


def _no_link_loss(monkeypatch):
    monkeypatch.setattr(runner_mod, "LOST_AFTER_CYCLES", 10**6)


def _no_readback(monkeypatch):
    monkeypatch.setattr(Supervisor, "readback", lambda self, *a: None)


def _no_reconnect_alarm(monkeypatch):
    monkeypatch.setattr(Supervisor, "_reconnect", lambda self, *a: None)


# Each case of the built-in suite, the reaction it checks, and the link it can run on fastest:
# faults that need no bus run as fast as possible through fmu:, the others on the emulated PLC.
REMOVED = [
    ("hoist setpoint offset +5 mA", _no_tracking, "fmu:"),
    ("hoist setpoint gain x1.25", _no_tracking, "fmu:"),
    ("hoist setpoint stuck", _no_tracking, "fmu:"),
    ("hoist speed feedback noise 400 rpm", _no_tracking, "fmu:"),
    ("hoist speed feedback dropout", _no_tracking, "fmu:"),
    ("hoist setpoint wire break", _no_ne43, "fmu:"),
    ("crowd setpoint wire break", _no_ne43, "fmu:"),
    ("heartbeat lost", _no_watchdog, "fmu:"),
    ("PLC switched to local", _no_plc_mode_check, "fmu:"),
    ("hoist encoder frozen", _no_tracking, "fmu:"),
    ("brakes closed under a running PLC", _no_tracking, "fmu:"),
    ("boulder: digging resistance x6", _no_stall_protection, "fmu:"),
    ("hoist drum jammed", _no_stall_protection, "fmu:"),
    ("crowd pinion jammed", _no_stall_protection, "fmu:"),
    ("PLC stopped by another client", _no_second_writer_checks, EMULATED),
    ("20 ms latency per request", _no_lateness_budget, EMULATED),
    ("jitter 0-20 ms on a quarter of the reads", _no_overrun_alarm, EMULATED),
    ("one write dropped", _no_missed_cycle_event, EMULATED),
    ("every request dropped", _no_link_loss, EMULATED),
    ("exception 4 on every write", _no_link_loss, EMULATED),
    ("hoist setpoint corrupted on the bus", _no_readback, EMULATED),
    ("connection closed once", _no_reconnect_alarm, EMULATED),
]


def test_every_case_of_the_builtin_suite_has_its_reaction_listed_here():
    assert sorted(name for name, _, _ in REMOVED) == sorted(suite_names())


@pytest.mark.parametrize("name,remove,link", REMOVED, ids=[r[0] for r in REMOVED])
def test_a_case_fails_when_its_reaction_is_removed(name, remove, link, tmp_path, monkeypatch, planned):
    fast = link == "fmu:"
    if fast:  # the emulated-PLC pass is the suite test's; show the fast link passes it too
        (ok,) = run_suite(None, tmp_path / "with", link=link, realtime=False, only=[name], planned=planned)
        assert ok.passed is True, ok.message
    remove(monkeypatch)
    (v,) = run_suite(None, tmp_path / "without", link=link, realtime=False if fast else None, only=[name],
                     planned=planned)
    assert v.passed is False, v.message
    assert "expected:" in v.message


def test_bus_faults_on_a_link_without_a_bus_are_not_applicable(tmp_path, planned):
    (v,) = run_suite(None, tmp_path, link="fmu:", realtime=False, only=["one write dropped"], planned=planned)
    assert v.passed is None and "needs a Modbus TCP link" in v.message
    suite = ET.parse(tmp_path / "junit.xml").getroot()
    assert suite.get("skipped") == "1" and suite.get("failures") == "0"


@pytest.mark.parametrize("entry,message", [
    ({"kind": "boulder", "at_s": 1, "expect": "alarm"}, "a boulder on the timeline is a resistance_spike"),
    ({"kind": "resistance_spike", "at_s": 1, "expect": "alarm"}, "value = 0 for resistance_spike: give the factor"),
    ({"kind": "motor_stall", "value": -5, "at_s": 1, "expect": "alarm"}, "give the jam torque at the motor shaft"),
    ({"kind": "motor_stall", "signal": "boom", "value": 100, "at_s": 1, "expect": "alarm"},
     "signal 'boom' for motor_stall: use hoist or crowd"),
    ({"kind": "flood", "at_s": 1, "expect": "alarm"}, "kind 'flood' unknown; known: offset"),
    ({"kind": "wire_break", "target": "feedback", "signal": "hoist_speed_rpm", "at_s": 1, "expect": "alarm"},
     "wire_break is a fault of an analog setpoint"),
    ({"kind": "offset", "signal": "boom", "at_s": 1, "expect": "alarm"}, "signal 'boom' for a setpoint fault"),
    ({"kind": "offset", "at_s": 1, "expect": "fault_code"}, "needs code ="),
    ({"kind": "offset", "at_s": -1, "expect": "alarm"}, "faults[1]: at_s: Input should be greater"),
    ({"kind": "offset", "at_s": 1, "expect": "explode"}, "faults[1]: expect:"),
    ({"kind": "drop", "registers": [5, 2], "at_s": 1, "expect": "alarm"}, "first <= last"),
    ({"kind": "offset", "at_s": 1, "expect": "alarm", "colour": "red"}, "faults[1]: colour: unknown key"),
])
def test_a_fault_that_cannot_be_injected_is_refused_naming_file_fault_and_key(entry, message):
    with pytest.raises(FaultError) as err:
        parse_faults([{"kind": "offset", "at_s": 0.5, "expect": "alarm"}, entry][1:], "suite.toml")
    assert str(err.value).startswith("suite.toml: faults[1]") and message in str(err.value)
    assert "\n" not in str(err.value)


def test_a_scenario_with_a_bad_fault_is_refused_by_hil_run(tmp_path, capsys):
    from hil.cli import main

    scen = tmp_path / "s.toml"
    scen.write_text('[scenario]\nrealtime = false\n[[faults]]\nkind = "offset"\nat_s = 1\nexpect = "alarm"\n'
                    '[[faults]]\nkind = "latency"\nat_s = "soon"\nexpect = "alarm"\n')
    assert main(["run", str(scen), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{scen}: faults[2]: at_s:" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()  # refused before anything ran


def test_hil_faults_runs_one_case_and_writes_junit(tmp_path, capsys):
    from hil.cli import main

    out = tmp_path / "faults"
    code = main(["faults", "--link", "fmu:", "--fast", "--only", "heartbeat lost", "--out", str(out)])
    stdout = capsys.readouterr().out
    assert code == 0, stdout
    assert "PASS  heartbeat lost" in stdout and "1 passed, 0 failed" in stdout
    case = ET.parse(out / "junit.xml").getroot().find(".//testcase")
    assert case.get("name") == "heartbeat lost" and case.find("failure") is None
    assert main(["faults", "--only", "no such fault", "--out", str(out)]) == 2
    assert "no fault named 'no such fault'" in capsys.readouterr().err


def test_hil_run_injects_a_scenarios_faults_and_exits_on_their_verdicts(tmp_path, capsys, planned):
    from hil.cli import main

    table = planned.plan_json.with_name("setpoints.csv")
    good = tmp_path / "good.toml"
    good.write_text(f'[scenario]\nsetpoints = "{table}"\nrealtime = false\nduration_s = 1.5\n'
                    '[[faults]]\nkind = "heartbeat_lost"\nat_s = 0.5\nduration_s = 1\nexpect = "watchdog_trip"\n'
                    'within_s = 0.4\n')
    assert main(["run", str(good), "--out", str(tmp_path / "good")]) == 0
    out = capsys.readouterr().out
    assert "run: fault after" in out and "PASS  heartbeat_lost at 0.5 s" in out
    assert (tmp_path / "good" / "faults.json").exists()
    # The same fault expected to cause an alarm only: the run stopped instead, so it fails (1).
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace('expect = "watchdog_trip"', 'expect = "alarm"'))
    assert main(["run", str(bad), "--out", str(tmp_path / "bad")]) == 1
    assert "FAIL  heartbeat_lost at 0.5 s" in capsys.readouterr().out
