"""Each supervision check on its own, at its boundary: what deviates, after how many cycles it
stops the run, with which outcome (exit code) and event kind, and what stays an alarm.

The runner-level tests (tests/test_supervision.py) show the checks through real links; these
feed the Supervisor cycle by cycle so that each threshold is tested on both sides."""

from __future__ import annotations

import pytest

from hil.rig import load_rig
from hil.runner import EXIT_CODES
from hil.supervision import DEVIATION, LATE, Alarm, Stop, Supervision, Supervisor
from plc_interface.link import STATUS_READY, STATUS_RUNNING, STATUS_STOPPED, Feedback, Setpoints, Status
from plc_interface.regmap import RegisterCodec

RUNNING = int(STATUS_READY | STATUS_RUNNING)
CYCLE = 0.01


def cfg(**kw) -> Supervision:
    base = dict(lateness_budget_s=0.02, deviation_cycles=3, readback=True, tracking_alarm_rpm=100.0,
                tracking_alarm_s=0.0)
    return Supervision(**{**base, **kw})


def sup(*, watchdog_s=0.05, plc_cycle_s=CYCLE, realtime=True, codec=None, **kw) -> Supervisor:
    return Supervisor(cfg(**kw), cycle_s=CYCLE, plc_cycle_s=plc_cycle_s, watchdog_s=watchdog_s, realtime=realtime,
                      codec=codec)


def fb(status=RUNNING, echo=0, counter=0, hoist_rpm=0.0, crowd_rpm=0.0, fault=0) -> Feedback:
    return Feedback(hoist_rpm, crowd_rpm, 0.0, 0.0, status, fault, echo, counter)


def step(s: Supervisor, k: int, f: Feedback, *, sent=None, t_s=None, now_ns=None, planned=(0.0, 0.0), reconnects=0,
         overrun=False):
    """Cycle k; the counter advances and the echo is current unless the feedback says otherwise."""
    t = k * CYCLE if t_s is None else t_s
    return s.feedback(k, t, int(round(t * 1e9)) if now_ns is None else now_ns, f,
                      f.heartbeat_echo if sent is None else sent, planned, reconnects, overrun)


def test_exit_codes_of_the_supervised_stops():
    assert EXIT_CODES[LATE] == 5 and EXIT_CODES[DEVIATION] == 6


# -- lateness ---------------------------------------------------------------------------------
def test_lateness_over_the_budget_stops_at_once_and_the_budget_itself_does_not():
    s = sup(lateness_budget_s=0.02)
    assert s.lateness(7, 0.07, 0.02) is None
    stop = s.lateness(7, 0.07, 0.0201)
    assert stop == Stop(LATE, "lateness", "cycle 7 at t = 0.070 s started 20.1 ms behind its schedule, over the "
                        "lateness budget of 20 ms (supervision.lateness_budget_s): the dig would run at the wrong time")
    assert s.lateness(8, 0.08, 0.5).message.startswith("cycle 8 at t = 0.080 s started 500.0 ms behind")
    assert sup(realtime=False).lateness(7, 0.07, 5.0) is None  # as fast as possible has no schedule


# -- setpoints read back ----------------------------------------------------------------------
WROTE = Setpoints(8.0, 12.0, 3)


@pytest.mark.parametrize(("held", "held_hb", "what"), [
    (Setpoints(8.0, 12.0, 3), 41, None),
    (Setpoints(8.0011, 11.9989, 3), 42, None),  # within a microamp plus rounding
    (Setpoints(8.0 + 0.0011, 12.0, 3), 42, None),
    (Setpoints(8.0012, 12.0, 3), 42, "hoist setpoint 8.001 mA (wrote 8.000)"),
    (Setpoints(8.0, 12.0012, 3), 42, "crowd setpoint 12.001 mA (wrote 12.000)"),
    (Setpoints(8.0, 12.0, 1), 42, "control word 0x0001 (wrote 0x0003)"),
    (Setpoints(8.0, 12.0, 3), 40, "heartbeat 40 (wrote 42)"),
])
def test_what_the_plc_holds_against_what_this_bench_wrote(held, held_hb, what):
    stop = sup().readback(5, held, held_hb, WROTE, 42)
    if what is None:
        assert stop is None
    else:
        assert stop == Stop(DEVIATION, "second_writer", f"cycle 5: the PLC holds {what}: another client writes this "
                            "PLC's command registers")


def test_read_back_heartbeat_wraps_and_every_difference_is_named():
    s = sup()
    assert s.readback(1, WROTE, 0xFFFF, WROTE, 0) is None  # one behind across the wrap
    assert s.readback(1, Setpoints(0.0011, 12.0, 3), 42, Setpoints(0.0, 12.0, 3), 42) is None  # the tolerance itself
    stop = s.readback(1, Setpoints(1.0, 2.0, 0), 7, WROTE, 42)
    assert stop.message == ("cycle 1: the PLC holds hoist setpoint 1.000 mA (wrote 8.000), crowd setpoint 2.000 mA "
                            "(wrote 12.000), control word 0x0000 (wrote 0x0003), heartbeat 7 (wrote 42): another client "
                            "writes this PLC's command registers")


def test_read_back_compares_in_register_units_with_a_codec():
    codec = RegisterCodec.from_rig(load_rig())
    s = sup(codec=codec)
    one = codec.register_to_setpoint_mA(codec.setpoint_to_register(8.0) + 1)
    assert s.readback(1, Setpoints(8.0, 12.0, 3), 42, WROTE, 42) is None
    assert s.readback(1, Setpoints(one, 12.0, 3), 42, WROTE, 42).kind == "second_writer"


# -- PLC state --------------------------------------------------------------------------------
def test_a_plc_that_never_enters_running_is_allowed_the_watchdog_time_then_stopped_in_n_cycles():
    s = sup(watchdog_s=0.05)
    for k in range(6):  # t = 0 .. 0.05 s: still settling (the boundary included)
        assert step(s, k, fb(status=STATUS_READY, counter=k)) == (None, [])
    stop, alarms = step(s, 6, fb(status=STATUS_READY, counter=6))
    assert stop is None and alarms == [Alarm("plc_not_running", "cycle 6: status word 0x0001 is not RUNNING")]
    assert step(s, 7, fb(status=STATUS_READY, counter=7)) == (None, [])
    stop, _ = step(s, 8, fb(status=STATUS_READY, counter=8, fault=9))
    assert stop == Stop(DEVIATION, "plc_not_running", "the PLC left RUNNING at t = 0.080 s: status word 0x0001, not "
                        "RUNNING in 3 of the last 9 cycles (fault code 9)")


def test_settling_lasts_n_cycles_when_the_watchdog_is_shorter():
    s = sup(watchdog_s=0.001, deviation_cycles=2)
    for k in range(3):  # up to t = 2 cycles
        assert step(s, k, fb(status=STATUS_READY, counter=k))[1] == []
    assert step(s, 3, fb(status=STATUS_READY, counter=3))[1][0].kind == "plc_not_running"


def test_a_plc_that_leaves_running_deviates_at_once_and_flickering_counts_over_3n_cycles():
    s = sup(watchdog_s=1.0, deviation_cycles=2)
    assert step(s, 0, fb(counter=0)) == (None, [])
    # RUNNING and STOPPED together is not running; no settling once RUNNING was seen
    stop, alarms = step(s, 1, fb(status=RUNNING | STATUS_STOPPED, counter=1))
    assert stop is None and [a.kind for a in alarms] == ["plc_not_running"]
    for k in range(2, 6):  # running again for the rest of the 3n = 6 cycle window
        assert step(s, k, fb(counter=k)) == (None, [])
    stop, _ = step(s, 6, fb(status=STATUS_READY, counter=6))
    assert stop.kind == "plc_not_running" and "2 of the last 6 cycles" in stop.message


def test_a_single_not_running_cycle_outside_the_window_is_forgotten():
    s = sup(watchdog_s=1.0, deviation_cycles=2)
    step(s, 0, fb(counter=0))
    step(s, 1, fb(status=STATUS_READY, counter=1))
    for k in range(2, 8):
        assert step(s, k, fb(counter=k))[0] is None
    stop, alarms = step(s, 8, fb(status=STATUS_READY, counter=8))
    assert stop is None and alarms[0].kind == "plc_not_running"  # the first of a new episode


def test_one_deviation_cycle_stops_in_the_cycle_it_shows():
    s = sup(deviation_cycles=1)
    step(s, 0, fb(counter=0))
    stop, alarms = step(s, 1, fb(status=STATUS_READY, counter=1))
    assert stop.kind == "plc_not_running" and alarms[0].kind == "plc_not_running"


# -- heartbeat echo ---------------------------------------------------------------------------
@pytest.mark.parametrize(("plc_cycle_s", "watchdog_s", "lag"), [(CYCLE, 0.001, 3), (0.1, 0.05, 12), (CYCLE, 0.2, 20),
                                                                (0.005, 0.0301, 4)])
def test_the_echo_may_lag_by_the_watchdog_time_or_the_plc_scan(plc_cycle_s, watchdog_s, lag):
    s = sup(plc_cycle_s=plc_cycle_s, watchdog_s=watchdog_s)
    assert s.echo_lag == lag
    assert step(s, 0, fb(echo=100), sent=100 + lag) == (None, [])  # as old as allowed
    stop, alarms = step(s, 1, fb(echo=100, counter=1), sent=101 + lag)
    assert stop is None and alarms == [Alarm("heartbeat_echo", f"cycle 1: heartbeat echo 100 is {lag + 1} behind the "
                                             f"{101 + lag} sent")]


def test_a_stale_echo_stops_after_n_cycles_in_a_row_and_a_fresh_one_resets_the_count():
    s = sup(watchdog_s=0.02, deviation_cycles=3)  # echo_lag 3
    step(s, 0, fb(echo=0))
    for k, sent in ((1, 4), (2, 5)):
        assert step(s, k, fb(echo=0, counter=k), sent=sent)[0] is None
    assert step(s, 3, fb(echo=6, counter=3), sent=6) == (None, [])  # fresh again
    assert step(s, 4, fb(echo=6, counter=4), sent=10)[1][0].kind == "heartbeat_echo"
    assert step(s, 5, fb(echo=6, counter=5), sent=11) == (None, [])
    stop, _ = step(s, 6, fb(echo=6, counter=6), sent=12)
    assert stop == Stop(DEVIATION, "heartbeat_echo", "the PLC echoes heartbeat 6 while this bench sent 12 (3 cycles): "
                        "it does not see this bench's heartbeat")


def test_the_echo_wraps_at_16_bits():
    s = sup(watchdog_s=0.02)
    assert step(s, 0, fb(echo=0xFFFE), sent=1) == (None, [])  # 3 behind across the wrap


def test_a_device_that_never_echoes_is_said_once_after_the_watchdog_time_and_never_stops():
    s = sup(watchdog_s=0.05, deviation_cycles=3)
    for k in range(6):
        assert step(s, k, fb(echo=0, counter=k), sent=100 + k) == (None, [])
    stop, alarms = step(s, 6, fb(echo=0, counter=6), sent=106)
    assert stop is None and alarms == [Alarm("heartbeat_echo", "cycle 6: the device has not echoed any heartbeat of "
                                             "this run (echo 0): heartbeat-echo supervision off for this run")]
    for k in range(7, 20):
        assert step(s, k, fb(echo=0, counter=k), sent=100 + k) == (None, [])


def test_the_no_echo_alarm_waits_n_cycles_when_the_watchdog_is_shorter():
    s = sup(watchdog_s=0.001, deviation_cycles=3)
    for k in range(4):  # up to t = 3 cycles
        assert step(s, k, fb(echo=0, counter=k), sent=100)[1] == []
    assert step(s, 4, fb(echo=0, counter=4), sent=100)[1][0].kind == "heartbeat_echo"


# -- cycle counter ----------------------------------------------------------------------------
def test_a_frozen_counter_stops_after_the_watchdog_time_not_before():
    s = sup(watchdog_s=0.05)
    ms = 1_000_000
    assert step(s, 0, fb(counter=5), now_ns=0) == (None, [])
    assert step(s, 5, fb(counter=5), now_ns=50 * ms) == (None, [])  # exactly the watchdog time
    stop, _ = step(s, 6, fb(counter=5), now_ns=51 * ms)
    assert stop == Stop(DEVIATION, "plc_counter_frozen", "the PLC cycle counter has not changed for 0.051 s (stuck at "
                        "5 at t = 0.060 s): the PLC answers but does not scan")
    # the time counts from the last change
    s = sup(watchdog_s=0.05)
    step(s, 0, fb(counter=5), now_ns=0)
    step(s, 3, fb(counter=6), now_ns=30 * ms)
    assert step(s, 8, fb(counter=6), now_ns=80 * ms) == (None, [])
    assert step(s, 9, fb(counter=6), now_ns=81 * ms)[0].kind == "plc_counter_frozen"


def test_a_frozen_counter_is_timed_to_the_nanosecond():
    s = sup(watchdog_s=2.0)
    step(s, 0, fb(counter=5), now_ns=0)
    assert step(s, 1, fb(counter=5), now_ns=2_000_000_000)[0] is None
    assert step(s, 2, fb(counter=5), now_ns=2_000_000_002)[0].kind == "plc_counter_frozen"


def test_a_frozen_counter_tolerates_three_cycles_when_the_watchdog_is_shorter():
    s = sup(watchdog_s=0.001)
    ms = 1_000_000
    step(s, 0, fb(counter=5), now_ns=0)
    assert step(s, 3, fb(counter=5), now_ns=30 * ms) == (None, [])
    assert step(s, 4, fb(counter=5), now_ns=31 * ms)[0].kind == "plc_counter_frozen"


def test_a_lock_step_plant_has_no_counter_of_its_own():
    s = sup(realtime=False, watchdog_s=0.05)
    step(s, 0, fb(counter=5), now_ns=0)
    assert step(s, 100, fb(counter=5), now_ns=10**10) == (None, [])


@pytest.mark.parametrize(("before", "after", "backwards"), [(100, 50, True), (100, 101, False), (0, 0x8000, False),
                                                            (0, 0x8001, True), (0xFFFF, 0, False)])
def test_a_counter_that_runs_backwards_is_an_alarm(before, after, backwards):
    s = sup()
    step(s, 0, fb(counter=before))
    stop, alarms = step(s, 1, fb(counter=after))
    assert stop is None
    expect = [Alarm("plc_counter_backwards", f"cycle 1: PLC cycle counter went back from {before} to {after} "
                    "(PLC restarted?)")] if backwards else []
    assert alarms == expect


# -- reconnects, overruns ---------------------------------------------------------------------
def test_a_reconnect_is_said_once_per_reconnect():
    s = sup()
    assert step(s, 0, fb(counter=0), reconnects=0) == (None, [])
    assert step(s, 1, fb(counter=1), reconnects=1)[1] == [Alarm("reconnect", "cycle 1: the link reconnected (1 so far)")]
    assert step(s, 2, fb(counter=2), reconnects=1)[1] == []
    assert step(s, 3, fb(counter=3), reconnects=3)[1] == [Alarm("reconnect", "cycle 3: the link reconnected (3 so far)")]


def test_a_cycle_is_no_overrun_unless_the_runner_says_so():
    s = sup()
    assert s.feedback(0, 0.0, 0, fb(), 0, (0.0, 0.0), 0) == (None, [])


def test_overruns_alarm_at_most_once_a_second_and_count_every_one():
    s = sup()
    assert step(s, 0, fb(counter=0), overrun=True)[1] == [
        Alarm("overrun", "cycle 0: the cycle's work ran into the next cycle (1 overrun(s) so far)")]
    assert step(s, 1, fb(counter=1), t_s=0.5, overrun=True)[1] == []
    assert step(s, 2, fb(counter=2), t_s=0.9, overrun=False)[1] == []
    assert step(s, 3, fb(counter=3), t_s=1.0, overrun=True)[1] == [
        Alarm("overrun", "cycle 3: the cycle's work ran into the next cycle (3 overrun(s) so far)")]


# -- tracking ---------------------------------------------------------------------------------
def test_tracking_alarms_above_its_limit_once_per_episode_and_never_stops():
    s = sup(tracking_alarm_rpm=100.0, tracking_alarm_s=0.0)  # the window is one cycle: rms = |error|
    assert step(s, 1, fb(counter=1, hoist_rpm=600.0), planned=(500.0, 0.0)) == (None, [])  # at the limit
    stop, alarms = step(s, 2, fb(counter=2, crowd_rpm=-101.0, hoist_rpm=640.0), planned=(600.0, 0.0))
    assert stop is None and alarms == [Alarm("tracking", "cycle 2: motor speed 101 rpm RMS off the plan over 0.01 s "
                                             "(hoist 640/600, crowd -101/0 rpm)")]
    assert step(s, 3, fb(counter=3, hoist_rpm=200.0), planned=(0.0, 0.0))[1] == []  # same episode
    assert step(s, 4, fb(counter=4, hoist_rpm=50.0), planned=(0.0, 0.0))[1] == []  # half the limit: not yet back
    assert step(s, 5, fb(counter=5, hoist_rpm=200.0), planned=(0.0, 0.0))[1] == []
    assert step(s, 6, fb(counter=6, hoist_rpm=49.0), planned=(0.0, 0.0))[1] == []  # back on track
    assert step(s, 7, fb(counter=7, hoist_rpm=200.0), planned=(0.0, 0.0))[1][0].kind == "tracking"


def test_tracking_compares_each_motor_with_its_own_plan():
    s = sup(tracking_alarm_rpm=100.0, tracking_alarm_s=0.0)
    assert step(s, 1, fb(counter=1, hoist_rpm=300.0, crowd_rpm=400.0), planned=(300.0, 400.0)) == (None, [])
    assert step(s, 2, fb(counter=2, hoist_rpm=300.0, crowd_rpm=299.0), planned=(300.0, 400.0))[1][0].kind == "tracking"


def test_perfect_tracking_never_alarms_however_tight_the_limit():
    s = sup(tracking_alarm_rpm=0.5, tracking_alarm_s=0.5)
    for k in range(100):
        assert step(s, k, fb(counter=k, hoist_rpm=700.0, crowd_rpm=-20.0), planned=(700.0, -20.0)) == (None, [])


def test_tracking_is_an_rms_over_its_window_not_a_single_sample():
    # window 0.5 s at 10 ms: each cycle weighs 2 %; a constant error of twice the limit
    # pushes the mean square past the limit's square on the 15th cycle (1 - 0.98^15 > 1/4)
    s = sup(tracking_alarm_rpm=100.0, tracking_alarm_s=0.5)
    for i in range(14):
        assert step(s, 100 + i, fb(counter=i, hoist_rpm=200.0), t_s=1.0 + i * CYCLE)[1] == []
    assert step(s, 114, fb(counter=14, hoist_rpm=200.0), t_s=1.14)[1][0].kind == "tracking"
    # and not before the window has passed since the start
    s = sup(tracking_alarm_rpm=100.0, tracking_alarm_s=0.05)
    for k in range(5):
        assert step(s, k, fb(counter=k, hoist_rpm=1000.0))[1] == []
    assert step(s, 5, fb(counter=5, hoist_rpm=1000.0))[1][0].kind == "tracking"


def test_the_first_stopping_check_wins_and_tracking_waits_for_a_clean_cycle():
    s = sup(deviation_cycles=1, watchdog_s=0.001)
    step(s, 0, fb(counter=0))
    stop, alarms = step(s, 1, fb(status=STATUS_READY, echo=0, counter=1, hoist_rpm=5000.0), sent=50)
    assert stop.kind == "plc_not_running" and [a.kind for a in alarms] == ["plc_not_running"]


# -- the PLC's mode (status bit REMOTE) -------------------------------------------------------------
REMOTE = int(Status.REMOTE)


def test_a_plc_that_reported_remote_and_clears_it_stops_the_run_in_that_cycle():
    s = sup()
    for k in range(3):
        assert step(s, k, fb(RUNNING | REMOTE)) == (None, [])
    stop, _ = step(s, 3, fb(RUNNING), t_s=0.0312)
    assert stop == Stop(DEVIATION, "plc_mode", "cycle 3: the PLC left remote mode at t = 0.031 s (status word 0x0003, "
                        "REMOTE clear): it no longer accepts this bench's commands")
    # remote reported only before the run (start_mode) counts as well: local at the first cycle stops
    s = sup()
    assert s.start_mode(fb(int(STATUS_STOPPED) | REMOTE)) is None
    assert step(s, 0, fb(RUNNING))[0].kind == "plc_mode"


def test_a_plc_that_never_reports_remote_is_not_checked_unless_the_rig_requires_it():
    s = sup()
    assert s.start_mode(fb(int(STATUS_STOPPED))) is None
    assert all(step(s, k, fb(RUNNING)) == (None, []) for k in range(5))
    s = sup(require_remote=True)
    refused = s.start_mode(fb(int(STATUS_STOPPED)))
    assert refused == Stop(DEVIATION, "plc_mode", "the PLC is not in remote mode (status word 0x0020, REMOTE clear): "
                           "it does not accept this bench's commands (supervision.require_remote); "
                           "this run writes nothing")
    assert s.start_mode(fb(int(STATUS_STOPPED) | REMOTE)) is None
    s = sup(require_remote=True)
    assert step(s, 0, fb(RUNNING | REMOTE)) == (None, [])
    assert step(s, 1, fb(RUNNING))[0].kind == "plc_mode"
