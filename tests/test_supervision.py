"""Supervision of a run: what the runner checks every cycle and how each deviation stops the run.

Scripted links show each check on its own (exact cycles); an emulated PLC over Modbus TCP with the
real FMU behind it shows the deviations a bench meets: another client writing STOP, two runners
on one PLC, a setpoint table out of range."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from hil.rig import parse_rig
from hil.runner import FINISHED, Runner, RunnerError
from hil.supervision import DEVIATION
from plc_interface.link import (
    CTRL_ENABLE,
    CTRL_RUN,
    CTRL_STOP,
    STATUS_READY,
    STATUS_RUNNING,
    Setpoints,
    Status,
    open_link,
)
from tests.test_runner import Events, ScriptedLink, profile


class DeviatingLink(ScriptedLink):
    """A scripted PLC that, from run write `at`, leaves RUNNING, echoes a foreign heartbeat, or
    holds foreign setpoints (as a second writer would leave them)."""

    def __init__(self, *, at, what, readback=False, reconnect_at=None):
        super().__init__()
        self.at, self.what, self.reconnect_at = at, what, reconnect_at
        self.reconnects = 0
        if readback:
            self.read_holding = self._read_holding

    def _late(self):
        return self.run_writes > self.at

    def write(self, sp):
        super().write(sp)
        if self.reconnect_at is not None and self.run_writes == self.reconnect_at:
            self.reconnects += 1
        if self.what == "stopped" and self._late():
            self.status = STATUS_READY  # still answering, no longer running

    def read(self):
        fb = super().read()
        if self.what == "echo" and self._late():
            fb = replace(fb, heartbeat_echo=4242)
        return fb

    def _read_holding(self):
        if not self.writes:
            return Setpoints(0.0, 0.0, 0), 0
        last = self.writes[-1]
        if self.what == "held" and self._late():
            return Setpoints(last.hoist_setpoint_mA, last.crowd_setpoint_mA, CTRL_STOP), self.hb
        return last, self.hb


def run(link, **kw):
    rec = Events()
    res = Runner(link, profile(), cycle_s=0.01, realtime=False, recorder=rec, progress=False, **kw).run()
    return res, rec


def test_a_plc_leaving_running_stops_the_run_on_the_third_cycle():
    res, rec = run(DeviatingLink(at=20, what="stopped"))
    assert res.outcome == DEVIATION and res.exit_code == 6
    assert res.cycles == 23  # run writes 21, 22, 23 see READY: stopped after the third
    assert "left RUNNING" in res.message and "0x0001, not RUNNING in 3 of the last 9 cycles" in res.message
    levels = [(k, lvl) for k, lvl, _ in rec.events if k == "plc_not_running"]
    assert levels == [("plc_not_running", "warning"), ("plc_not_running", "error")]
    assert rec.kinds()[-2:] == ["stop", DEVIATION]


def test_a_foreign_heartbeat_echo_stops_the_run_within_three_cycles():
    res, rec = run(DeviatingLink(at=20, what="echo"))
    assert res.outcome == DEVIATION and res.cycles == 23
    assert "echoes heartbeat 4242" in res.message
    # One cycle of a stale echo is an alarm, not a stop: the check counts consecutive cycles.
    assert ("heartbeat_echo", "warning") in [(k, lvl) for k, lvl, _ in rec.events]


def test_setpoints_read_back_different_from_those_written_stop_the_next_cycle():
    link = DeviatingLink(at=10, what="held", readback=True)
    res, rec = run(link)
    assert res.outcome == DEVIATION and res.cycles == 11  # cycle 11's read-back shows it; 11 is not sent
    assert "control word 0x0008 (wrote 0x0003)" in res.message and "another client" in res.message
    assert rec.kinds()[-3:] == ["second_writer", "stop", DEVIATION]
    assert link.writes[-1].control_word == CTRL_STOP
    # The same device without the deviation runs to the end with the read-back on every cycle.
    res, _ = run(DeviatingLink(at=10, what="none", readback=True))
    assert res.outcome == FINISHED


def test_a_reconnect_is_an_event_and_the_run_goes_on():
    res, rec = run(DeviatingLink(at=10**9, what="none", reconnect_at=15))
    assert res.outcome == FINISHED
    assert [(k, lvl) for k, lvl, _ in rec.events if k == "reconnect"] == [("reconnect", "warning")]


def test_a_link_timeout_not_below_the_watchdog_is_refused():
    link = ScriptedLink()
    link.timeout_s, link.retries = 0.1, 1
    with pytest.raises(RunnerError, match=r"timeout 0.1 s x 2 attempt\(s\) is not below the PLC watchdog 0.2 s"):
        Runner(link, profile(), cycle_s=0.01, realtime=False, watchdog_s=0.2)
    link.retries = 0
    Runner(link, profile(), cycle_s=0.01, realtime=False, watchdog_s=0.2)  # 0.1 s < 0.2 s: accepted


def test_a_rig_whose_timeout_is_not_below_its_watchdog_is_refused_at_load():
    from hil.rig import RigError

    with pytest.raises(RigError, match=r"bench.toml: plc: .*timeout_s 0.5 s x 1 attempt\(s\) = 0.5 s must be below "
                                       r"watchdog_s 0.2 s"):
        parse_rig("[plc]\ntimeout_s = 0.5\n", "bench.toml")
    with pytest.raises(RigError, match="must be below watchdog_s"):
        parse_rig("[plc]\ntimeout_s = 0.08\nretries = 2\nwatchdog_s = 0.2\n", "bench.toml")
    assert parse_rig("[plc]\ntimeout_s = 0.5\nwatchdog_s = 1.0\n", "bench.toml").plc.timeout_s == 0.5


def test_a_setpoint_table_out_of_range_is_refused_before_the_link_opens(tmp_path, monkeypatch):
    import hil.session as session
    from hil.scenario import load_scenario
    from planner.profile import ProfileError

    table = tmp_path / "setpoints.csv"
    profile(0.2).write_csv(table)
    lines = table.read_text().splitlines()
    fields = lines[6].split(",")
    fields[2] = "30"  # crowd_setpoint_mA of row 6, above plc.setpoint_max_mA = 24
    lines[6] = ",".join(fields)
    table.write_text("\n".join(lines) + "\n")
    (tmp_path / "scenario.toml").write_text(f'[scenario]\nsetpoints = "{table}"\nrealtime = false\n')
    opened = []
    monkeypatch.setattr(session, "open_link", lambda *a, **k: opened.append(a))
    scenario = load_scenario(tmp_path / "scenario.toml")
    with pytest.raises(ProfileError, match=r"setpoints.csv: row 6 \(t = 0.05 s\): column crowd_setpoint_mA: "
                                           r"30.0 mA is outside 0..24 mA"):
        session.run_session(scenario, tmp_path / "run", progress=False)
    assert opened == [] and not (tmp_path / "run" / "run.mcap").exists()
    # With 4-20 mA a row below the NE43 band (a wire break to the PLC) is refused the same way.
    rig420 = parse_rig('[signal]\nrange = "4-20mA"\n', "420.toml")
    low = session.Planned(profile(0.2))  # starts at 0 mA
    with pytest.raises(ProfileError, match=r"row 1 \(t = 0 s\): column hoist_setpoint_mA: 0.0 mA is outside 3.6..21"):
        session.run_session(replace(scenario, rig=rig420), tmp_path / "run420", planned=low, progress=False)


# -- against the emulated PLC over Modbus TCP ------------------------------------------------------

@pytest.fixture
def emulated(fmu_path):
    from hil.faults import unguarded_plc_kwargs
    from plc_interface.emulated_plc import EmulatedPLC
    from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory

    # The PLC runs in this process: a link timeout with slack for a busy machine (below the watchdog).
    rig = parse_rig("[plc]\ntimeout_s = 0.1\n", "test-rig.toml")
    # A PLC that lets any client write (as most do): the bench's supervision is what is tested.
    plc = EmulatedPLC(rig, fmu_plant_factory(rig, str(fmu_path), None, None), plant_fault_mask=fmu_fault_mask(),
                      **unguarded_plc_kwargs())
    plc.start()
    yield rig, plc
    plc.stop()


def modbus_run(rig, plc, duration_s, *, rec=None, **kw):
    link = open_link(plc.url, rig)
    link.open()
    try:
        rec = rec if rec is not None else Events()
        runner = Runner(link, profile(duration_s), cycle_s=rig.plc.cycle_s, realtime=True, settle_s=0.0,
                        recorder=rec, watchdog_s=rig.plc.watchdog_s, plc_cycle_s=rig.plc.cycle_s,
                        supervision=rig.supervision, progress=False, **kw)
        return runner.run(), rec
    finally:
        link.close()


class TimedEvents(Events):
    """Events with the cycle each was logged in (the runner passes t_s)."""

    def __init__(self):
        super().__init__()
        self.cycles_at: list[tuple[int, float]] = []
        self.event_cycles: list[tuple[str, str, int]] = []

    def event(self, t_ns, kind, message, level="info", t_s=0.0):
        super().event(t_ns, kind, message, level, t_s)
        self.event_cycles.append((kind, level, round(t_s / 0.01)))
        if level == "error" and not hasattr(self, "stop_cycle"):
            self.stop_cycle = round(t_s / 0.01)

    def feedback(self, t_ns, **f):
        super().feedback(t_ns, **f)
        self.cycles_at.append((f["cycle"], time.monotonic()))


def stop_writer(url_port, rec, after_cycles, done):
    """Another Modbus client writing "control word = STOP" in a loop (function 6), as in the issue,
    from the time the run has recorded `after_cycles` cycles."""
    from pymodbus.client import ModbusTcpClient

    first = []

    def loop():
        client = ModbusTcpClient("127.0.0.1", port=url_port, timeout=0.5)
        client.connect()
        while len(rec.cycles_at) < after_cycles and not done.is_set():
            time.sleep(0.002)
        while not done.is_set():
            client.write_register(2, CTRL_STOP, device_id=1)
            if not first:
                first.append(time.monotonic())
            time.sleep(0.005)
        client.close()

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t, first


@pytest.mark.parametrize("readback", [True, False], ids=["read-back", "state-only"])
def test_another_client_writing_stop_during_a_run_stops_it_within_three_cycles(emulated, readback):
    rig, plc = emulated
    rig = rig.model_copy(update={"supervision": rig.supervision.model_copy(update={"readback": readback})})
    done = threading.Event()
    rec = TimedEvents()
    writer, first = stop_writer(plc.address[1], rec, 50, done)
    try:
        res, rec = modbus_run(rig, plc, 3.0, rec=rec)
    finally:
        done.set()
        writer.join(5)
    assert res.outcome == DEVIATION and res.exit_code == 6, res.message
    kind = "second_writer" if readback else "plc_not_running"
    assert [k for k, lvl, _ in rec.events if lvl == "error"][0] == kind, rec.events[-6:]
    # Counted in cycles, not milliseconds.
    k0 = sum(1 for _k, t in rec.cycles_at if t < first[0])  # the first cycle after the first write
    assert k0 >= 50
    if readback:  # what the other client wrote is in the registers at the next read-back
        assert 0 <= rec.stop_cycle - k0 <= 3, (k0, rec.stop_cycle)
    else:
        # The PLC's state shows the STOP only when one of its scans falls on it (the bench's
        # RUN and the other client's STOP alternate): the first cycle it shows is an alarm, and
        # the run stops once it has shown in 3 of the last 9 cycles.
        status = [(f["cycle"], f["status_word"]) for f in rec.feedbacks]
        k1 = next(k for k, sw in status if k >= 50 and not sw & STATUS_RUNNING)
        assert ("plc_not_running", "warning", k1) in rec.event_cycles, (k1, rec.event_cycles[-8:])
        assert rec.stop_cycle - k1 <= 9, (k1, rec.stop_cycle)
    assert res.cycles < 250  # it did not run on to the end


def test_a_second_runner_on_the_same_plc_is_refused_and_leaves_the_first_alone(emulated):
    rig, plc = emulated
    results = {}
    first = threading.Thread(target=lambda: results.setdefault("a", modbus_run(rig, plc, 2.0)))
    first.start()
    time.sleep(1.0)
    second, rec_b = modbus_run(rig, plc, 2.0)
    first.join(30)
    res_a, _ = results["a"]
    assert second.outcome == DEVIATION and second.exit_code == 6
    assert "another client is driving this PLC" in second.message
    assert "stop" not in rec_b.kinds()  # it wrote nothing, not even a stop
    assert res_a.outcome == FINISHED, res_a.message


def test_a_second_runner_that_cannot_check_first_is_detected_by_the_first(emulated):
    rig, plc = emulated
    results = {}
    first = threading.Thread(target=lambda: results.setdefault("a", modbus_run(rig, plc, 3.0)))
    first.start()
    time.sleep(1.0)
    blind = rig.model_copy(update={"supervision": rig.supervision.model_copy(update={"readback": False})})
    modbus_run(blind, plc, 0.3)
    first.join(30)
    res_a, rec_a = results["a"]
    assert res_a.outcome == DEVIATION and "another client writes" in res_a.message, res_a.message
    assert "second_writer" in rec_a.kinds()


def test_a_run_on_the_emulated_plc_without_deviations_finishes_with_no_alarm(emulated):
    rig, plc = emulated
    res, rec = modbus_run(rig, plc, 1.0)
    assert res.outcome == FINISHED, res.message
    # No alarm but overruns, which a loaded machine may have (they do not stop a run).
    assert [e for e in rec.events if e[1] != "info" and e[0] != "overrun"] == []
    status = np.array([f["status_word"] for f in rec.feedbacks])
    assert np.all(status[3:] & STATUS_RUNNING)  # running from the PLC's first scans of the run bit
    assert {f["control_word"] for f in rec.setpoints} == {CTRL_ENABLE | CTRL_RUN}


def test_a_device_that_never_echoes_the_heartbeat_is_an_alarm_not_a_stop():
    """CANopen drives that cannot map the echo report 0: said once, and the run goes on."""
    link = DeviatingLink(at=-1, what="echo")  # echo 4242 from the first run cycle on
    res, rec = run(link)
    assert res.outcome == FINISHED, res.message
    echo = [(lvl, m) for k, lvl, m in rec.events if k == "heartbeat_echo"]
    assert len(echo) == 1 and echo[0][0] == "warning" and "supervision off" in echo[0][1]


# -- the PLC's mode (status bit REMOTE) -------------------------------------------------------------

class ModeLink(ScriptedLink):
    """A scripted PLC that reports REMOTE and, from run write `local_at`, turns to local (REMOTE
    clear, not running); with has_bit=False it never reports the bit (a core-map PLC)."""

    def __init__(self, *, has_bit=True, local_at=None):
        super().__init__()
        self.has_bit, self.local_at = has_bit, local_at

    def read(self):
        fb = super().read()
        if not self.has_bit:
            return fb
        if self.local_at is not None and self.run_writes > self.local_at:
            return replace(fb, status_word=fb.status_word & ~STATUS_RUNNING)
        return replace(fb, status_word=fb.status_word | Status.REMOTE)


def test_a_plc_switched_to_local_under_the_run_stops_it_in_that_cycle():
    res, rec = run(ModeLink(local_at=20))
    assert res.outcome == DEVIATION and res.exit_code == 6
    assert res.cycles == 21 and "left remote mode" in res.message  # the first cycle that shows it
    assert [k for k, lvl, _ in rec.events if lvl == "error"][0] == "plc_mode"
    # the same PLC left in remote finishes; one that never reports the bit (the core map) is not checked
    assert run(ModeLink())[0].outcome == FINISHED
    assert run(ModeLink(has_bit=False))[0].outcome == FINISHED


def test_require_remote_refuses_a_plc_not_in_remote_before_anything_is_written():
    rig = parse_rig("[supervision]\nrequire_remote = true\n", "remote.toml")
    link = ModeLink(has_bit=False)
    res, rec = run(link, supervision=rig.supervision)
    assert res.outcome == DEVIATION and res.exit_code == 6 and "not in remote mode" in res.message
    assert link.writes == [] and rec.kinds()[-2:] == ["plc_mode", DEVIATION]  # not even a stop
    assert run(ModeLink(), supervision=rig.supervision)[0].outcome == FINISHED


def test_the_runner_waits_for_ready_and_does_not_run_a_plc_that_never_takes_the_enable(fmu_path):
    """READY means "enabled, no fault": a PLC in local never gets there, so the bench never sends
    the run bit (a READY that only meant "no fault" would let it run into a PLC in local)."""
    from plc_interface.fmu_link import FmuLink, fmu_plant_factory

    rig = parse_rig("", "rig.toml")
    make = fmu_plant_factory(rig, str(fmu_path), None, None)

    class Local:  # the PLC's I/O image with its mode switch at local
        def __init__(self):
            self.plant = make()

        def set_inputs(self, *a, **k):
            self.plant.set_inputs(*a, **k)

        def step(self):
            return {**self.plant.step(), "mode_remote": 0.0}

    link = FmuLink(rig, Local)
    link.open()
    sent = []
    link.write = lambda sp, w=link.write: sent.append(sp) or w(sp)
    try:
        res, rec = run(link, enable_timeout_s=0.2)
    finally:
        link.close()
    assert res.outcome == "error" and res.exit_code == 7
    assert "did not report ready within 0.2 s of enable" in res.message and "stopped" in res.message
    assert not any(sp.control_word & CTRL_RUN for sp in sent)
    # in remote the same link gets READY a scan after the enable, and the run finishes
    link = FmuLink(rig, make)
    link.open()
    try:
        res, rec = run(link)
    finally:
        link.close()
    assert res.outcome == FINISHED and any("drives enabled after 1 cycle(s)" in m for _k, _l, m in rec.events)
