"""The cycle runner's own logic, against a scripted link: schedule without drift, safe start and
stop, link loss within three cycles, PLC faults, Ctrl-C. (End-to-end runs through the real links
are in test_hil_end_to_end.py.)"""

from __future__ import annotations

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


class FakeClock:
    """A monotonic clock the test drives: sleeping advances it, every reading costs 1 us (so the
    runner's final spin ends), and a link can spend scripted work time on it."""

    def __init__(self):
        self.now_ns = 1_000_000_000

    def __call__(self):
        self.now_ns += 1_000
        return self.now_ns

    def sleep(self, s):
        self.now_ns += int(s * 1e9)


class SlowCycleLink(ScriptedLink):
    """Cycle `slow_cycle` of the run takes `work_s` (the device answers late)."""

    def __init__(self, clock, slow_cycle, work_s):
        super().__init__(lockstep=False)
        self.clock, self.slow_cycle, self.work_s = clock, slow_cycle, work_s
        self.run_starts: list[int] = []

    def write(self, sp):
        super().write(sp)
        if sp.control_word == CTRL_ENABLE | CTRL_RUN:
            self.run_starts.append(self.clock.now_ns)
            if len(self.run_starts) == self.slow_cycle + 1:
                self.clock.sleep(self.work_s)


def realtime_run(monkeypatch, slow_cycle, work_s, **kw):
    import hil.runner as runner_mod

    clock = FakeClock()
    monkeypatch.setattr(runner_mod.time, "sleep", clock.sleep)
    link, rec = SlowCycleLink(clock, slow_cycle, work_s), Events()
    res = Runner(link, profile(0.3), cycle_s=0.01, realtime=True, settle_s=0.0, recorder=rec, progress=False,
                 clock_ns=clock, wall_ns=clock, **kw).run()
    return res, link, rec


def test_real_time_schedule_is_absolute_and_reports_lateness(monkeypatch):
    """Cycle 5 takes 25 ms of a 10 ms cycle: cycles 6 and 7 start 15 and 5 ms late, cycle 8 is back
    on the schedule (absolute: nothing drifts), and the two cycles that ran over are counted.
    A schedule that slept one period after each cycle would start every later cycle late."""
    res, link, rec = realtime_run(monkeypatch, slow_cycle=5, work_s=0.025)
    assert res.outcome == FINISHED and res.cycles == 31
    starts = (np.array(link.run_starts) - link.run_starts[0]) / 1e9
    expected = np.arange(31) * 0.01
    expected[6], expected[7] = 0.075, 0.075  # both start as soon as cycle 5 ends
    np.testing.assert_allclose(starts, expected, atol=50e-6)
    late = np.array([t["lateness_s"] for t in rec.timings])
    np.testing.assert_allclose(late[[5, 6, 7, 8, 30]], [0.0, 0.015, 0.005, 0.0, 0.0], atol=50e-6)
    np.testing.assert_allclose(res.lateness_s, late)
    assert res.overruns == 2 and [t["overrun"] for t in rec.timings].count(True) == 2
    assert res.timing_summary()["lateness_max_s"] == pytest.approx(0.015, abs=50e-6)


def test_a_run_later_than_its_budget_stops_within_one_cycle(monkeypatch):
    """300 ms of work in cycle 5 with a 250 ms budget: cycle 6 starts 290 ms late and is not sent."""
    res, link, rec = realtime_run(monkeypatch, slow_cycle=5, work_s=0.300)
    assert res.outcome == "late" and res.exit_code == 5
    assert res.cycles == 6 and len(link.run_starts) == 6  # cycle 6 never went out
    assert link.writes[-1].control_word == CTRL_STOP
    late = [e for e in rec.events if e[0] == "lateness"]
    assert late and late[0][1] == "error" and "290.0 ms behind" in late[0][2]
    assert rec.kinds()[-3:] == ["lateness", "stop", "late"]
    # Within the budget the same slowness only shows in the timing.
    res, _, _ = realtime_run(monkeypatch, slow_cycle=5, work_s=0.200)
    assert res.outcome == FINISHED and res.lateness_s.max() == pytest.approx(0.190, abs=50e-6)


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
