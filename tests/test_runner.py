"""The cycle runner's own logic, against a scripted link: schedule without drift, safe start and
stop, link loss within three cycles, PLC faults, Ctrl-C. (End-to-end runs through the real links
are in test_hil_end_to_end.py.)"""

from __future__ import annotations

import time

import numpy as np
import pytest

from hil.runner import FAULT, FINISHED, INTERRUPTED, LINK_LOST, Runner, RunnerError
from planner.profile import SetpointProfile
from plc_interface.link import (
    CTRL_ENABLE,
    CTRL_FAULT_RESET,
    CTRL_RUN,
    CTRL_STOP,
    STATUS_FAULT,
    STATUS_READY,
    STATUS_RUNNING,
    Feedback,
    Link,
    LinkLost,
)


class ScriptedLink(Link):
    """A link whose device is a few lines of script: it echoes what it is sent."""

    scheme = "scripted"

    def __init__(self, *, lockstep=True, fail_from=None, fault_at=None, ready_after=2, fault_at_start=False,
                 interrupt_at=None):
        super().__init__()
        self._lockstep = lockstep
        self.fail_from, self.fault_at, self.ready_after = fail_from, fault_at, ready_after
        self.interrupt_at = interrupt_at
        self.writes: list = []
        self.status = STATUS_FAULT if fault_at_start else 0
        self.enables = 0
        self.run_writes = 0
        self.counter = 0
        self.hb = 0

    @property
    def lockstep(self):
        return self._lockstep

    def open(self):
        pass

    def close(self):
        pass

    def write(self, sp):
        if self.fail_from is not None and self.run_writes >= self.fail_from:
            raise LinkLost("scripted device: connection reset")
        self.writes.append(sp)
        if sp.control_word & CTRL_FAULT_RESET:
            self.status = 0
        elif sp.control_word & CTRL_STOP:
            self.status &= ~(STATUS_RUNNING | STATUS_READY)
        elif sp.control_word == CTRL_ENABLE:
            self.enables += 1
            if self.enables >= self.ready_after:
                self.status |= STATUS_READY
        elif sp.control_word == CTRL_ENABLE | CTRL_RUN:
            self.run_writes += 1
            self.status |= STATUS_RUNNING
            if self.fault_at is not None and self.run_writes > self.fault_at:
                self.status |= STATUS_FAULT
            if self.interrupt_at is not None and self.run_writes > self.interrupt_at:
                raise KeyboardInterrupt
        self.counter += 1

    def _send_heartbeat(self, value):
        self.hb = value

    def read(self):
        last = self.writes[-1] if self.writes else None
        h = last.hoist_setpoint_mA * 73.0 if last else 0.0
        return Feedback(h, 0.0, 0.0, 0.0, self.status, 7 if self.status & STATUS_FAULT else 0, self.hb,
                        self.counter)


def profile(duration_s=0.5, cycle_s=0.01):
    t = np.arange(0, duration_s + 1e-9, cycle_s)
    mA = 10 * np.sin(np.pi * t / duration_s) ** 2
    cols = {"time_s": t, "hoist_setpoint_mA": mA, "crowd_setpoint_mA": mA / 2, "hoist_speed_rpm": mA * 73,
            "crowd_speed_rpm": mA * 36, "hoist_force_N": mA, "crowd_force_N": mA}
    return SetpointProfile(cols, cycle_s)


class Events:
    def __init__(self):
        self.events, self.setpoints, self.feedbacks, self.timings = [], [], [], []

    def event(self, t_ns, kind, message, level="info", t_s=0.0):
        self.events.append((kind, level, message))

    def setpoint(self, t_ns, **f):
        self.setpoints.append(f)

    def feedback(self, t_ns, **f):
        self.feedbacks.append(f)

    def timing(self, t_ns, **f):
        self.timings.append(f)

    def kinds(self):
        return [e[0] for e in self.events]


def test_lockstep_run_streams_the_whole_profile_then_stops_safely():
    link, rec = ScriptedLink(), Events()
    res = Runner(link, profile(), cycle_s=0.01, realtime=False, settle_s=0.1, recorder=rec, progress=False).run()
    assert res.outcome == FINISHED and res.exit_code == 0
    assert res.cycles == 61 == len(rec.feedbacks)
    # Enable with zero setpoints first, run, and the last thing sent is the stop.
    first_run = next(i for i, s in enumerate(link.writes) if s.control_word == CTRL_ENABLE | CTRL_RUN)
    assert all(s.control_word == CTRL_ENABLE and s.hoist_setpoint_mA == 0 for s in link.writes[:first_run])
    assert link.writes[-1].control_word == CTRL_STOP and link.writes[-1].hoist_setpoint_mA == 0
    sent = np.array([s["hoist_setpoint_mA"] for s in rec.setpoints])
    np.testing.assert_allclose(sent[:51], profile()["hoist_setpoint_mA"], atol=1e-12)
    assert np.all(sent[51:] == 0)  # settle: zero after the profile
    assert rec.kinds()[:2] == ["start", "enabled"] and rec.kinds()[-2:] == ["stop", FINISHED]


def test_runner_resamples_a_profile_onto_a_faster_cycle():
    link, rec = ScriptedLink(), Events()
    Runner(link, profile(), cycle_s=0.001, realtime=False, settle_s=0.0, recorder=rec, progress=False).run()
    sent = np.array([s["hoist_setpoint_mA"] for s in rec.setpoints])
    t = np.array([s["t_s"] for s in rec.setpoints])
    np.testing.assert_allclose(sent, np.interp(t, profile().time_s, profile()["hoist_setpoint_mA"]), atol=1e-9)


def test_real_time_schedule_is_absolute_and_reports_lateness():
    link, rec = ScriptedLink(lockstep=False), Events()
    t0 = time.monotonic()
    res = Runner(link, profile(0.3), cycle_s=0.01, realtime=True, settle_s=0.0, recorder=rec, progress=False).run()
    elapsed = time.monotonic() - t0
    assert res.outcome == FINISHED and res.cycles == 31
    assert elapsed >= 0.30  # 30 periods after the first cycle, whatever the load
    sched = np.array([t["scheduled_s"] for t in rec.timings])
    np.testing.assert_allclose(np.diff(sched), 0.01)
    assert res.lateness_s.min() >= 0.0
    assert set(res.timing_summary()) >= {"lateness_p50_s", "lateness_p99_s", "lateness_max_s", "overruns"}


def test_fast_mode_is_refused_for_a_link_with_its_own_clock():
    with pytest.raises(RunnerError, match="real time"):
        Runner(ScriptedLink(lockstep=False), profile(), cycle_s=0.01, realtime=False)


def test_link_loss_is_detected_within_three_cycles():
    link, rec = ScriptedLink(fail_from=20), Events()
    res = Runner(link, profile(), cycle_s=0.01, realtime=False, recorder=rec, progress=False).run()
    assert res.outcome == LINK_LOST and res.exit_code != 0
    assert res.cycles == 20
    assert rec.kinds().count("missed_cycle") == 3
    assert "3 consecutive cycles failed" in res.message and "connection reset" in res.message
    assert rec.kinds()[-1] == LINK_LOST


def test_a_plc_fault_stops_the_run():
    link, rec = ScriptedLink(fault_at=10), Events()
    res = Runner(link, profile(), cycle_s=0.01, realtime=False, recorder=rec, progress=False).run()
    assert res.outcome == FAULT and res.exit_code == 4
    assert "fault code 7" in res.message and res.cycles == 11
    assert link.writes[-1].control_word == CTRL_STOP


def test_a_fault_present_at_start_is_reset_first():
    link, rec = ScriptedLink(fault_at_start=True), Events()
    res = Runner(link, profile(0.1), cycle_s=0.01, realtime=False, recorder=rec, progress=False).run()
    assert res.outcome == FINISHED
    assert link.writes[0].control_word == CTRL_FAULT_RESET
    assert "fault_reset" in rec.kinds()


def test_a_plc_that_never_becomes_ready_is_an_error_with_its_status():
    link = ScriptedLink(ready_after=10**9)
    res = Runner(link, profile(0.1), cycle_s=0.01, realtime=False, enable_timeout_s=0.05, progress=False).run()
    assert res.outcome == "error" and "did not report ready" in res.message and res.exit_code == 7
    assert link.writes[-1].control_word == CTRL_STOP


def test_ctrl_c_stops_safely():
    link, rec = ScriptedLink(interrupt_at=5), Events()
    res = Runner(link, profile(), cycle_s=0.01, realtime=False, recorder=rec, progress=False).run()
    assert res.outcome == INTERRUPTED and res.exit_code == 130
    assert link.writes[-1].control_word == CTRL_STOP
    assert rec.kinds()[-2:] == ["stop", INTERRUPTED]


def test_a_lockstep_plant_stepping_another_cycle_is_refused():
    link = ScriptedLink()
    link.cycle_s = 0.01
    with pytest.raises(RunnerError, match="steps 0.01 s a cycle"):
        Runner(link, profile(), cycle_s=0.001, realtime=False)


def test_a_session_closes_a_link_interrupted_while_it_opens(tmp_path, monkeypatch):
    """Ctrl-C during a slow connect: the half-open link is closed and the recording finished."""
    from dataclasses import replace

    import hil.session as session
    from hil.scenario import load_scenario
    from logs.reader import read_recording

    class HalfOpen(ScriptedLink):
        closed = 0

        def open(self):
            raise KeyboardInterrupt

        def close(self):
            HalfOpen.closed += 1

    monkeypatch.setattr(session, "open_link", lambda url, rig, **kw: HalfOpen())
    scenario = replace(load_scenario(None), link="scripted:", realtime=False)
    with pytest.raises(KeyboardInterrupt):
        session.run_session(scenario, tmp_path, planned=session.Planned(profile()), progress=False)
    assert HalfOpen.closed == 1
    rec = read_recording(tmp_path / "run.mcap")
    assert not rec.truncated and rec.events[-1]["kind"] == "interrupted"
