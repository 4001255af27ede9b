"""The PLC scan logic: state machine, watchdog, NE43 checks, plant faults (transport-free).

The plant here records what the PLC hands it; the Modbus and fmu: tests run the same logic in
front of the real FMU.
"""

from __future__ import annotations

import pytest

from hil.rig import load_rig, parse_rig
from plc_interface.link import (
    CTRL_ENABLE,
    CTRL_FAULT_RESET,
    CTRL_RUN,
    CTRL_STOP,
    STATUS_FAULT,
    STATUS_READY,
    STATUS_RUNNING,
    STATUS_STOPPED,
    STATUS_WATCHDOG,
    STATUS_WIRE_BREAK,
    Setpoints,
    Status,
)
from plc_interface.plc_logic import FaultCode, PlcLogic, PlcState

RUN = CTRL_ENABLE | CTRL_RUN


class RecordingPlant:
    def __init__(self, fail_at=None):
        self.inputs = []
        self.fail_at = fail_at

    def set_inputs(self, hoist_setpoint_mA, crowd_setpoint_mA, enable=True):
        self.inputs.append((hoist_setpoint_mA, crowd_setpoint_mA, enable))

    def step(self):
        if self.fail_at is not None and len(self.inputs) >= self.fail_at:
            raise RuntimeError("fmi2DoStep returned fmi2Error")
        h, c, en = self.inputs[-1]
        return {"hoist_speed_rpm": 73.0 * h, "crowd_speed_rpm": 71.5 * c, "hoist_force_N": 1.0,
                "crowd_force_N": 2.0, "teeth_y_m": 2.5, "status_word": 0}


def make(rig=None, **kw):
    plant = RecordingPlant(**kw)
    return PlcLogic(rig or load_rig(), plant), plant


def test_starts_stopped_with_outputs_at_zero_and_drives_disabled():
    plc, plant = make()
    res = plc.scan(Setpoints(10.0, 5.0, 0), 0, 0.0)
    assert res.state == PlcState.STOPPED
    assert plant.inputs[-1] == (0.0, 0.0, False)
    assert res.feedback.status_word == STATUS_STOPPED | Status.REMOTE  # not enabled: not ready
    assert res.feedback.fault_code == 0 and res.feedback.cycle_counter == 1


def test_enable_then_run_passes_the_setpoints_to_the_plant_and_stop_wins():
    plc, plant = make()
    res = plc.scan(Setpoints(10.0, 5.0, CTRL_ENABLE), 1, 0.00)
    assert res.state == PlcState.READY and res.feedback.status_word == STATUS_READY | STATUS_STOPPED | Status.REMOTE
    assert plant.inputs[-1] == (0.0, 0.0, True)  # enabled, holding zero speed
    res = plc.scan(Setpoints(10.0, 5.0, RUN), 2, 0.01)
    assert res.state == PlcState.RUNNING and plant.inputs[-1] == (10.0, 5.0, True)
    assert res.feedback.status_word == STATUS_READY | STATUS_RUNNING | Status.REMOTE
    assert res.feedback.hoist_speed_rpm == 730.0 and res.feedback.extra["teeth_y_m"] == 2.5
    assert res.feedback.heartbeat_echo == 2
    res = plc.scan(Setpoints(10.0, 5.0, RUN | CTRL_STOP), 3, 0.02)
    assert res.state == PlcState.STOPPED and plant.inputs[-1] == (0.0, 0.0, False)


def test_watchdog_trips_on_a_stale_heartbeat_and_holds_until_a_fault_reset():
    plc, plant = make()
    t, hb = 0.0, 0
    for _ in range(10):  # a live heartbeat: no trip
        hb += 1
        t += 0.01
        assert plc.scan(Setpoints(10.0, 5.0, RUN), hb, t).state == PlcState.RUNNING
    t_last = t
    while t - t_last <= 0.2 + 1e-9:  # heartbeat frozen for the watchdog time: still running
        t += 0.01
        res = plc.scan(Setpoints(10.0, 5.0, RUN), hb, t)
        if t - t_last <= 0.2 - 1e-9:
            assert res.state == PlcState.RUNNING
    t += 0.01
    res = plc.scan(Setpoints(10.0, 5.0, RUN), hb, t)
    assert res.state == PlcState.FAULT
    assert res.feedback.status_word == STATUS_FAULT | STATUS_WATCHDOG | STATUS_STOPPED | Status.REMOTE
    assert res.feedback.fault_code == FaultCode.WATCHDOG
    assert plant.inputs[-1] == (0.0, 0.0, False)  # setpoints zero, drives stopped
    for _ in range(5):  # a heartbeat that comes back does not clear the latch
        hb += 1
        t += 0.01
        assert plc.scan(Setpoints(10.0, 5.0, RUN), hb, t).state == PlcState.FAULT
    hb += 1
    t += 0.01
    res = plc.scan(Setpoints(0.0, 0.0, CTRL_FAULT_RESET), hb, t)
    assert res.state == PlcState.STOPPED and res.feedback.fault_code == 0
    assert res.feedback.status_word == STATUS_STOPPED | Status.REMOTE  # cleared; ready once enabled
    hb += 1
    t += 0.01
    assert plc.scan(Setpoints(10.0, 5.0, RUN), hb, t).state == PlcState.RUNNING


def test_watchdog_sleeps_while_the_bench_does_not_ask_for_enable():
    plc, _ = make()
    for k in range(100):  # 1 s idle without heartbeat
        assert plc.scan(Setpoints(0.0, 0.0, 0), 0, k * 0.01).feedback.fault_code == 0
    # Enabling after a long idle arms a fresh timer.
    assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 0, 1.0).state == PlcState.READY
    assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 0, 1.15).state == PlcState.READY
    assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 0, 1.25).state == PlcState.FAULT


def test_fault_reset_is_edge_triggered():
    plc, _ = make()
    plc.scan(Setpoints(0, 0, CTRL_FAULT_RESET | CTRL_ENABLE), 0, 0.0)  # held reset bit
    res = plc.scan(Setpoints(0, 0, CTRL_FAULT_RESET | CTRL_ENABLE), 0, 0.5)
    assert res.feedback.fault_code == FaultCode.WATCHDOG  # a held bit does not keep clearing
    assert plc.scan(Setpoints(0, 0, 0), 1, 0.51).feedback.fault_code == FaultCode.WATCHDOG
    assert plc.scan(Setpoints(0, 0, CTRL_FAULT_RESET), 2, 0.52).feedback.fault_code == 0


@pytest.mark.parametrize(
    "hoist, crowd, code",
    [(2.0, 12.0, FaultCode.HOIST_WIRE_BREAK), (12.0, 0.0, FaultCode.CROWD_WIRE_BREAK),
     (21.5, 12.0, FaultCode.HOIST_SHORT), (12.0, 22.0, FaultCode.CROWD_SHORT)],
)
def test_ne43_wire_break_and_short_with_4_20mA(hoist, crowd, code):
    rig = parse_rig('[signal]\nrange = "4-20mA"\n', "ne43.toml")
    plc, plant = make(rig)
    assert plc.scan(Setpoints(4.0, 4.0, CTRL_ENABLE), 1, 0.0).state == PlcState.READY
    assert plant.inputs[-1] == (4.0, 4.0, True)  # the range's zero, not 0 mA
    res = plc.scan(Setpoints(hoist, crowd, RUN), 2, 0.01)
    assert res.state == PlcState.FAULT and res.feedback.fault_code == code
    assert res.feedback.status_word & STATUS_WIRE_BREAK and plant.inputs[-1] == (4.0, 4.0, False)


def test_0_20mA_has_no_wire_break_detection():
    plc, plant = make()
    assert plc.scan(Setpoints(0.0, 0.0, RUN), 1, 0.0).state == PlcState.RUNNING
    assert plc.scan(Setpoints(21.5, 0.0, RUN), 2, 0.01).state == PlcState.RUNNING


def test_a_plant_error_latches_a_plant_fault_and_keeps_the_last_outputs():
    plc, _ = make(fail_at=3)
    plc.scan(Setpoints(10.0, 0.0, RUN), 1, 0.0)
    plc.scan(Setpoints(10.0, 0.0, RUN), 2, 0.01)
    res = plc.scan(Setpoints(10.0, 0.0, RUN), 3, 0.02)
    assert res.state == PlcState.FAULT and res.feedback.fault_code == FaultCode.PLANT
    assert res.feedback.hoist_speed_rpm == 730.0


def test_cycle_counter_wraps_at_16_bits():
    plc, _ = make()
    plc.cycle_counter = 0xFFFE
    assert plc.scan(Setpoints(0, 0, 0), 0, 0).feedback.cycle_counter == 0xFFFF
    assert plc.scan(Setpoints(0, 0, 0), 0, 0).feedback.cycle_counter == 0


# -- boundaries and paths the mutation tests (docs/mutation.md) showed unguarded -------------------
class ScriptedPlant:
    """A plant whose step() returns the given outputs (or raises, or returns None)."""

    def __init__(self, outputs, fail_from=None):
        self.outputs, self.fail_from, self.steps = outputs, fail_from, 0
        self.inputs = None

    def set_inputs(self, hoist_setpoint_mA, crowd_setpoint_mA, enable=True):
        self.inputs = (hoist_setpoint_mA, crowd_setpoint_mA, enable)

    def step(self):
        self.steps += 1
        if self.fail_from is not None and self.steps >= self.fail_from:
            raise RuntimeError("fmi2DoStep returned fmi2Error")
        return self.outputs


def test_a_fresh_plc_is_stopped_in_remote_and_not_ready_before_its_first_scan():
    plc, _ = make()
    assert plc.state is PlcState.STOPPED and plc.fault is FaultCode.NONE
    assert plc.status_word() == STATUS_STOPPED | Status.REMOTE  # READY needs the bench's enable


@pytest.mark.parametrize("watchdog_s", [0.2, 0.25, 0.5])
def test_the_watchdog_trips_just_after_the_configured_time_not_at_it(watchdog_s):
    rig = parse_rig(f"[plc]\nwatchdog_s = {watchdog_s}\ntimeout_s = 0.01\n", "wd.toml")
    plc, _ = make(rig)
    assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 5, 0.0).state == PlcState.READY
    # Exactly watchdog_s after the last change: the heartbeat is not yet older than the limit.
    assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 5, watchdog_s).state == PlcState.READY
    res = plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 5, watchdog_s + 1e-6)
    assert res.state == PlcState.FAULT and res.feedback.fault_code == FaultCode.WATCHDOG


def test_a_fault_reset_gives_a_fresh_watchdog_period_even_with_the_heartbeat_still_frozen():
    plc, _ = make()
    plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 9, 0.0)
    assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 9, 0.3).feedback.fault_code == FaultCode.WATCHDOG
    res = plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE | CTRL_FAULT_RESET), 9, 1.0)
    assert res.state == PlcState.READY and res.feedback.fault_code == 0
    assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 9, 1.2).state == PlcState.READY
    assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 9, 1.21).feedback.fault_code == FaultCode.WATCHDOG


def test_the_fault_latch_holds_without_an_explicit_reset_and_logs_the_fault_and_the_reset(caplog):
    plc, _ = make()
    with caplog.at_level("INFO", logger="plc_interface.plc_logic"):
        plc.scan(Setpoints(10.0, 5.0, RUN), 1, 0.0)
        res = plc.scan(Setpoints(10.0, 5.0, RUN), 1, 0.25)
        assert res.feedback.fault_code == FaultCode.WATCHDOG
        # The cause gone (live heartbeat, stop, enable again): still latched.
        for k, cw in enumerate((RUN, CTRL_STOP, 0, CTRL_ENABLE, RUN)):
            assert plc.scan(Setpoints(10.0, 5.0, cw), 2 + k, 0.26 + 0.01 * k).state == PlcState.FAULT
        plc.scan(Setpoints(0.0, 0.0, CTRL_FAULT_RESET), 10, 0.4)
    assert [r.getMessage() for r in caplog.records] == ["PLC fault WATCHDOG (1) at 0.250 s", "PLC fault WATCHDOG reset"]
    assert [r.levelname for r in caplog.records] == ["WARNING", "INFO"]


def test_ne43_is_checked_only_on_what_the_plc_drives_while_running():
    rig = parse_rig('[signal]\nrange = "4-20mA"\n', "ne43.toml")
    plc, plant = make(rig)
    # Enabled (not running) with setpoints at a wire-break level: the outputs sit at 4 mA, no fault.
    res = plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 1, 0.0)
    assert res.state == PlcState.READY and res.feedback.fault_code == 0
    assert (res.hoist_output_mA, res.crowd_output_mA) == (4.0, 4.0)
    res = plc.scan(Setpoints(12.0, 8.0, RUN), 2, 0.01)
    assert res.state == PlcState.RUNNING and (res.hoist_output_mA, res.crowd_output_mA) == (12.0, 8.0)
    res = plc.scan(Setpoints(12.0, 1.0, RUN), 3, 0.02)
    assert res.feedback.fault_code == FaultCode.CROWD_WIRE_BREAK
    assert res.feedback.status_word == STATUS_FAULT | STATUS_WIRE_BREAK | STATUS_STOPPED | Status.REMOTE


def test_plant_status_bits_fault_the_plc_only_where_the_mask_says():
    outputs = {"hoist_speed_rpm": 1.0, "crowd_speed_rpm": 2.0, "hoist_force_N": 3.0, "crowd_force_N": 4.0,
               "status_word": 0b0110}
    plc = PlcLogic(load_rig(), ScriptedPlant(outputs))  # no mask: plant bits are data, not faults
    assert plc.scan(Setpoints(5.0, 5.0, RUN), 1, 0.0).state == PlcState.RUNNING
    plc = PlcLogic(load_rig(), ScriptedPlant(outputs), plant_fault_mask=0b1001)  # mask misses the bits
    res = plc.scan(Setpoints(5.0, 5.0, RUN), 1, 0.0)
    assert res.state == PlcState.RUNNING and res.feedback.extra["plant_status_word"] == 6.0
    no_word = {k: v for k, v in outputs.items() if k != "status_word"}
    plc = PlcLogic(load_rig(), ScriptedPlant(no_word), plant_fault_mask=0b1)  # a plant without the word
    assert plc.scan(Setpoints(5.0, 5.0, RUN), 1, 0.0).state == PlcState.RUNNING
    plant = ScriptedPlant(outputs)
    plc = PlcLogic(load_rig(), plant, plant_fault_mask=0b0100)
    res = plc.scan(Setpoints(5.0, 5.0, RUN), 1, 0.02)
    assert res.state == PlcState.FAULT and res.feedback.fault_code == FaultCode.PLANT
    res = plc.scan(Setpoints(5.0, 5.0, RUN), 2, 0.03)
    assert res.state == PlcState.FAULT and plant.inputs == (0.0, 0.0, False)


def test_a_plant_that_fails_on_its_first_step_is_a_plant_fault_with_zero_feedback(caplog):
    plc = PlcLogic(load_rig(), ScriptedPlant({}, fail_from=1), plant_fault_mask=0b1)
    with caplog.at_level("WARNING", logger="plc_interface.plc_logic"):
        res = plc.scan(Setpoints(5.0, 5.0, RUN), 1, 0.0)
    assert res.state == PlcState.FAULT and res.feedback.fault_code == FaultCode.PLANT
    assert (res.feedback.hoist_speed_rpm, res.feedback.crowd_force_N) == (0.0, 0.0)
    assert "plant step failed: fmi2DoStep returned fmi2Error" in [r.getMessage() for r in caplog.records]


def test_feedback_carries_each_plant_output_once_and_never_a_non_finite_value():
    outputs = {"hoist_speed_rpm": 730.5, "crowd_speed_rpm": -12.5, "hoist_force_N": 3.1e5, "mode": "digging",
               "crowd_force_N": -2.2e4, "teeth_y_m": 2.5, "status_word": 3}
    fb = PlcLogic(load_rig(), ScriptedPlant(outputs)).scan(Setpoints(1.0, 1.0, RUN), 4, 0.0).feedback
    assert (fb.hoist_speed_rpm, fb.crowd_speed_rpm, fb.hoist_force_N, fb.crowd_force_N) == (730.5, -12.5, 3.1e5, -2.2e4)
    # The four measured values are not repeated in extra; the plant's own status word is renamed
    # so it cannot be taken for the PLC's; a non-numeric output is skipped, not the ones after it.
    assert fb.extra == {"teeth_y_m": 2.5, "plant_status_word": 3.0}
    assert fb.status_word == STATUS_READY | STATUS_RUNNING | Status.REMOTE and fb.heartbeat_echo == 4
    bad = {"hoist_speed_rpm": float("nan"), "crowd_speed_rpm": float("-inf"), "hoist_force_N": float("inf")}
    fb = PlcLogic(load_rig(), ScriptedPlant(bad)).scan(Setpoints(1.0, 1.0, RUN), 4, 0.0).feedback
    assert (fb.hoist_speed_rpm, fb.crowd_speed_rpm, fb.hoist_force_N, fb.crowd_force_N) == (0.0, 0.0, 0.0, 0.0)
    # No outputs at all (a plant that has not stepped): zeros.
    empty = PlcLogic(load_rig(), ScriptedPlant({})).feedback(None, 70000)
    assert (empty.hoist_speed_rpm, empty.crowd_force_N, empty.extra, empty.heartbeat_echo) == (0.0, 0.0, {}, 70000 & 0xFFFF)


class TorquePlant(RecordingPlant):
    """A plant whose hoist torque and speed the test sets."""

    torque_Nm, speed_rpm = 0.0, 0.0

    def step(self):
        out = super().step()
        out.update(hoist_torque_Nm=self.torque_Nm, hoist_speed_rpm=self.speed_rpm)
        return out


@pytest.mark.parametrize("torque_frac, speed_rpm, stalls", [
    (1.0, 20.0, True),      # at the torque limit, not turning: stalled
    (-1.0, -20.0, True),    # either direction
    (1.0, 300.0, False),    # at the limit but turning (accelerating a heavy load)
    (0.9, 0.0, False),      # standing still below the limit (holding)
])
def test_a_drive_at_its_torque_limit_that_does_not_turn_faults_after_the_stall_time(torque_frac, speed_rpm, stalls):
    rig = load_rig()
    plant = TorquePlant()
    plc = PlcLogic(rig, plant)
    hd = rig.drives.hoist
    plant.torque_Nm, plant.speed_rpm = torque_frac * hd.overload * hd.rated_torque_Nm, speed_rpm
    t, hb, codes = 0.0, 0, []
    while t < rig.plc.stall_s + 0.1:
        hb += 1
        codes.append(plc.scan(Setpoints(10.0, 5.0, RUN), hb, t).feedback.fault_code)
        t += 0.01
    if not stalls:
        assert set(codes) == {0}
        return
    first = codes.index(FaultCode.HOIST_STALL)
    assert first * 0.01 == pytest.approx(rig.plc.stall_s, abs=0.011)  # after the stall time, not before
    assert set(codes[:first]) == {0} and plant.inputs[-1] == (0.0, 0.0, False)


def test_a_stall_is_only_counted_while_running_and_stall_s_0_turns_it_off():
    plant = TorquePlant()
    rig = load_rig()
    hd = rig.drives.hoist
    plant.torque_Nm = hd.overload * hd.rated_torque_Nm
    plc = PlcLogic(rig, plant)
    for k in range(100):  # READY for 1 s with the torque reading at the limit: no stall
        assert plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), k, k * 0.01).feedback.fault_code == 0
    off = PlcLogic(parse_rig("[plc]\nstall_s = 0\n", "off.toml"), plant)
    for k in range(100):
        assert off.scan(Setpoints(10.0, 5.0, RUN), k, k * 0.01).feedback.fault_code == 0


class SwitchPlant(RecordingPlant):
    """A plant whose I/O image carries the PLC's local/remote switch."""

    remote = 1.0

    def step(self):
        return {**super().step(), "mode_remote": self.remote}


def test_in_local_the_bench_is_not_obeyed_and_back_in_remote_run_needs_a_fresh_edge():
    plant = SwitchPlant()
    plc = PlcLogic(load_rig(), plant)
    assert plc.scan(Setpoints(10.0, 5.0, RUN), 1, 0.00).feedback.status_word & Status.REMOTE
    plant.remote = 0.0  # the operator turns the key; the PLC reads it at its next scan
    plc.scan(Setpoints(10.0, 5.0, RUN), 2, 0.01)
    for k in range(3, 40):  # 0.4 s without a heartbeat change: the watchdog sleeps in local
        res = plc.scan(Setpoints(10.0, 5.0, RUN), 3, k * 0.01)
        assert res.state == PlcState.STOPPED and res.feedback.fault_code == 0
        assert res.feedback.status_word == STATUS_STOPPED and plant.inputs[-1] == (0.0, 0.0, False)
    plant.remote = 1.0
    plc.scan(Setpoints(10.0, 5.0, RUN), 4, 0.40)
    res = plc.scan(Setpoints(10.0, 5.0, RUN), 5, 0.41)  # remote again, run still standing: not obeyed
    assert res.state == PlcState.READY and res.feedback.status_word == STATUS_READY | STATUS_STOPPED | Status.REMOTE
    plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 6, 0.42)  # the bench clears run ...
    assert plc.scan(Setpoints(10.0, 5.0, RUN), 7, 0.43).state == PlcState.RUNNING  # ... and sets it again


class TwoDrivePlant(RecordingPlant):
    """A plant whose torques and speeds (either drive, or none at all) the test sets."""

    values: dict = {}

    def step(self):
        out = {k: v for k, v in super().step().items() if not k.endswith("_speed_rpm")}
        out.update(self.values)
        return out


def _limit_Nm(rig, drive):
    d = getattr(rig.drives, drive)
    return d.overload * d.rated_torque_Nm


def _run_until(plc, t_end, t0=0.0, dt=0.25):
    """Scan while running from t0 to t_end (inclusive) every dt; the results by time."""
    out, t, hb = {}, t0, 0
    while t <= t_end + 1e-9:
        hb += 1
        out[t] = plc.scan(Setpoints(10.0, 5.0, RUN), hb, t)
        t += dt
    return out


def test_the_crowd_stalls_alone_and_trips_exactly_at_the_stall_time_from_when_it_began():
    rig = parse_rig("[plc]\nstall_s = 0.5\n", "stall.toml")
    plant = TwoDrivePlant()
    plant.values = {"hoist_torque_Nm": 0.0, "hoist_speed_rpm": 500.0,  # the hoist turns freely
                    "crowd_torque_Nm": -0.98 * _limit_Nm(rig, "crowd"), "crowd_speed_rpm": 0.0}
    plc = PlcLogic(rig, plant)
    res = _run_until(plc, 10.5, t0=10.0)  # the stall begins at t = 10 s, not at 0
    assert [r.feedback.fault_code for r in res.values()] == [0, 0, FaultCode.CROWD_STALL]
    assert res[10.5].state == PlcState.FAULT and res[10.5].feedback.status_word & STATUS_FAULT


def test_a_stall_that_lets_go_restarts_its_timer_and_the_limits_are_inclusive_where_documented():
    rig = parse_rig("[plc]\nstall_s = 0.5\nstall_speed_rpm = 40.0\n", "stall.toml")
    plant = TwoDrivePlant()
    at_limit = {"hoist_torque_Nm": 0.98 * _limit_Nm(rig, "hoist"), "hoist_speed_rpm": 39.0}
    plant.values = at_limit
    plc = PlcLogic(rig, plant)
    assert plc.scan(Setpoints(10.0, 5.0, RUN), 1, 0.0).feedback.fault_code == 0
    assert plc.scan(Setpoints(10.0, 5.0, RUN), 2, 0.25).feedback.fault_code == 0
    plant.values = {**at_limit, "hoist_speed_rpm": 40.0}  # at the stall speed: turning, not stalled
    assert plc.scan(Setpoints(10.0, 5.0, RUN), 3, 0.5).feedback.fault_code == 0
    plant.values = at_limit  # stalled again: the timer starts over
    assert plc.scan(Setpoints(10.0, 5.0, RUN), 4, 0.75).feedback.fault_code == 0
    assert plc.scan(Setpoints(10.0, 5.0, RUN), 5, 1.0).feedback.fault_code == 0
    assert plc.scan(Setpoints(10.0, 5.0, RUN), 6, 1.25).feedback.fault_code == FaultCode.HOIST_STALL


def test_a_plant_without_torque_or_speed_outputs_is_never_taken_for_stalled_nor_for_turning():
    # A torque limit just under 1 N m and a stall speed below 1 rpm: a missing torque must read as
    # 0 (not stalled), a missing or zero speed as 0 (standing still).
    rig = parse_rig("[drives.hoist]\nrated_torque_Nm = 0.7\noverload = 1.4\n[plc]\nstall_speed_rpm = 0.5\n", "tiny.toml")
    plant = TwoDrivePlant()
    plant.values = {}  # neither torque nor speed
    assert {r.feedback.fault_code for r in _run_until(PlcLogic(rig, plant), 1.0).values()} == {0}
    plant.values = {"hoist_torque_Nm": 0.0, "hoist_speed_rpm": 0.0}
    assert {r.feedback.fault_code for r in _run_until(PlcLogic(rig, plant), 1.0).values()} == {0}
    plant.values = {"hoist_torque_Nm": _limit_Nm(rig, "hoist")}  # at the limit, no speed output: standing
    codes = [r.feedback.fault_code for r in _run_until(PlcLogic(rig, plant), 1.0).values()]
    assert FaultCode.HOIST_STALL in codes
    plant.values = {"hoist_torque_Nm": _limit_Nm(rig, "hoist"), "hoist_speed_rpm": 0.0}
    codes = [r.feedback.fault_code for r in _run_until(PlcLogic(rig, plant), 1.0).values()]
    assert FaultCode.HOIST_STALL in codes


@pytest.mark.parametrize("switch, remote", [(0.5, True), (0.49, False), (1.0, True), (0.0, False)])
def test_the_mode_switch_reads_remote_from_half_scale_up(switch, remote):
    plant = SwitchPlant()
    plant.remote = switch
    plc = PlcLogic(load_rig(), plant)
    plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 1, 0.0)  # the switch is read from the I/O image the scan left
    res = plc.scan(Setpoints(0.0, 0.0, CTRL_ENABLE), 2, 0.01)
    assert bool(res.feedback.status_word & Status.REMOTE) is remote
