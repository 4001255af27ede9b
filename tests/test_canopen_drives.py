"""The CANopen master against the emulated CiA 402 drives with the real FMU plant behind them:
the whole state machine, velocity mode, PDOs on SYNC, forces from torque, heartbeat loss, fault
reset, out-of-range setpoints, and a profile streamed by the rig's own runner."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from fmu.plant import ShovelPlant
from hil.rig import parse_rig
from hil.runner import FINISHED, Runner
from planner.profile import SetpointProfile
from planner.signal import mA_to_rpm, rpm_to_mA
from plc_interface.canopen_link import CanopenRangeError
from plc_interface.cia402 import ERR_HEARTBEAT, State
from plc_interface.cia402_drive import EmulatedDrives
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
    LinkTimeout,
    Setpoints,
    open_link,
)

RUN = CTRL_ENABLE | CTRL_RUN
_n = itertools.count()


@pytest.fixture(scope="module")
def rig():
    return parse_rig('[plant]\nset = "ideal"\n')  # the drives and their link on their own: ideal load cells, no noise


@pytest.fixture
def bench(rig, fmu_path):
    """Plant + emulated drives + an open link on a fresh virtual channel."""
    channel = f"test-drives-{time.monotonic_ns()}-{next(_n)}"
    with ShovelPlant(fmu_path, rig, step_s=rig.plc.cycle_s) as plant:
        with EmulatedDrives(rig, plant, channel=channel) as emu:
            link = open_link(f"canopen://virtual/{channel}", rig)
            link.open()
            try:
                yield link, emu, plant
            finally:
                link.close()


def cycle(link, sp: Setpoints, heartbeat: bool = True):
    """One cycle as the runner does it: write, heartbeat, read."""
    link.write(sp)
    if heartbeat:
        link.heartbeat()
    return link.read()


def states(link):
    return link.states["hoist"], link.states["crowd"]


def test_the_whole_state_machine_with_the_fmu_plant(rig, bench):
    link, emu, plant = bench
    fb = link.read()
    assert states(link) == (State.SWITCH_ON_DISABLED,) * 2
    assert fb.status_word & STATUS_STOPPED and not fb.status_word & (STATUS_READY | STATUS_FAULT)
    assert fb.fault_code == 0

    # Enable: shutdown, then switch on -> ready (switched on), not yet running.
    fb = cycle(link, Setpoints(0.0, 0.0, CTRL_ENABLE))
    assert states(link) == (State.READY_TO_SWITCH_ON,) * 2
    fb = cycle(link, Setpoints(0.0, 0.0, CTRL_ENABLE))
    assert states(link) == (State.SWITCHED_ON,) * 2
    assert fb.status_word & STATUS_READY and not fb.status_word & STATUS_RUNNING

    # Run: enable operation; the drives follow the vl target the mA setpoint stands for.
    h_mA, c_mA = 10.0, 8.0
    h_rpm = float(mA_to_rpm(h_mA, rig.signal.hoist_full_scale_rpm, rig.signal))
    c_rpm = float(mA_to_rpm(c_mA, rig.signal.crowd_full_scale_rpm, rig.signal))
    fb = cycle(link, Setpoints(h_mA, c_mA, RUN))
    assert states(link) == (State.OPERATION_ENABLED,) * 2
    assert fb.status_word & STATUS_RUNNING and fb.status_word & STATUS_READY
    assert emu.hoist.target_rpm == round(h_rpm) and emu.crowd.target_rpm == round(c_rpm)
    counters, echoes, sent, forces, plant_forces = [], [], [], [], [emu.outputs()["hoist_force_N"]]
    for _ in range(150):
        link.write(Setpoints(h_mA, c_mA, RUN))
        sent.append(link.heartbeat())
        fb = link.read()
        counters.append(fb.cycle_counter)
        echoes.append(fb.heartbeat_echo)
        forces.append((fb.hoist_force_N, fb.extra["hoist_force_statics_N"]))
        plant_forces.append(emu.outputs()["hoist_force_N"])
    assert np.all(np.diff(counters) == 1)  # one plant step per SYNC, none lost or doubled
    # The counter rides in the RPDO written before heartbeat(): the echo is the previous cycle's.
    assert echoes[1:] == sent[:-1]
    assert fb.hoist_speed_rpm == pytest.approx(h_rpm, rel=0.03)
    assert fb.crowd_speed_rpm == pytest.approx(c_rpm, rel=0.03)
    # Forces from torque actual through the drive train agree with the plant's rope and handle
    # forces at steady speed (the per-mille torque quantises to ~26 N on the hoist).
    out = emu.outputs()
    assert fb.extra["hoist_torque_Nm"] == pytest.approx(out["hoist_torque_Nm"], abs=rig.drives.hoist.rated_torque_Nm / 1000)
    assert fb.hoist_force_N == pytest.approx(out["hoist_force_N"], rel=0.03, abs=40)
    assert fb.crowd_force_N == pytest.approx(out["crowd_force_N"], rel=0.03, abs=40)
    assert fb.hoist_force_N > 1000  # the hoist holds the dipper: a real load, not a zero
    # Shaft power T w from torque and velocity actual: the plant's own power output.
    assert fb.extra["hoist_power_W"] == pytest.approx(out["hoist_power_W"], rel=0.03)
    assert fb.extra["crowd_power_W"] == pytest.approx(out["crowd_power_W"], rel=0.05, abs=20)
    # While the motor accelerates, its torque also accelerates its own inertia: removing J dw/dt
    # (w from successive velocity samples) brings the estimate to the plant's rope force.
    # Sample k carries the plant's state after step k - 1, hence the shift by one.
    est, statics = np.array(forces[:40]).T
    rope = np.array(plant_forces[:40])
    err_comp, err_statics = np.sqrt(np.mean((est - rope) ** 2)), np.sqrt(np.mean((statics - rope) ** 2))
    assert err_comp < 0.5 * err_statics, (err_comp, err_statics)

    # Enable without run: disable operation -> switched on; the plant's brakes stop the motion.
    fb = cycle(link, Setpoints(h_mA, c_mA, CTRL_ENABLE))
    assert states(link) == (State.SWITCHED_ON,) * 2
    assert fb.status_word & STATUS_READY and not fb.status_word & STATUS_RUNNING
    for _ in range(100):
        fb = cycle(link, Setpoints(h_mA, c_mA, CTRL_ENABLE))
    assert abs(fb.hoist_speed_rpm) < 20 and abs(fb.crowd_speed_rpm) < 20

    # Run again, then stop: quick stop, decelerate, switch on disabled.
    for _ in range(80):
        fb = cycle(link, Setpoints(h_mA, c_mA, RUN))
    assert fb.hoist_speed_rpm == pytest.approx(h_rpm, rel=0.05)
    fb = cycle(link, Setpoints(0.0, 0.0, CTRL_STOP))
    assert states(link) == (State.QUICK_STOP_ACTIVE,) * 2
    assert not fb.status_word & (STATUS_RUNNING | STATUS_STOPPED)
    for _ in range(200):
        fb = cycle(link, Setpoints(0.0, 0.0, CTRL_STOP))
        if fb.status_word & STATUS_STOPPED:
            break
    assert states(link) == (State.SWITCH_ON_DISABLED,) * 2
    # With both power stages off the plant applies its brakes: at rest from the next sample on.
    fb = cycle(link, Setpoints(0.0, 0.0, CTRL_STOP))
    assert abs(fb.hoist_speed_rpm) < 0.01 * rig.drives.hoist.rated_speed_rpm + 1
    assert abs(fb.crowd_speed_rpm) < 0.01 * rig.drives.crowd.rated_speed_rpm + 1
    assert fb.fault_code == 0 and fb.status_word & STATUS_STOPPED


def _run_to_speed(link, h_mA=10.0, c_mA=8.0, n=60):
    for cw in (CTRL_ENABLE, CTRL_ENABLE):
        cycle(link, Setpoints(0.0, 0.0, cw))
    for _ in range(n):
        fb = cycle(link, Setpoints(h_mA, c_mA, RUN))
    assert fb.status_word & STATUS_RUNNING
    return fb


def test_heartbeat_loss_trips_both_drives_until_a_fault_reset(rig, bench, caplog):
    link, emu, plant = bench
    fb = _run_to_speed(link)
    assert fb.hoist_speed_rpm > 500
    # The bench keeps cycling but stops sending its heartbeat for longer than the watchdog time.
    t0 = time.monotonic()
    while time.monotonic() - t0 < rig.plc.watchdog_s * 1.5:
        fb = cycle(link, Setpoints(10.0, 8.0, RUN), heartbeat=False)
        time.sleep(0.005)
    assert states(link) == (State.FAULT,) * 2
    assert fb.status_word & STATUS_FAULT and fb.status_word & STATUS_WATCHDOG
    assert fb.fault_code == ERR_HEARTBEAT
    assert not fb.status_word & STATUS_RUNNING
    # Each drive announced its fault with an emergency message, which the master logs.
    emcy = [r.getMessage() for r in caplog.records if "EMCY 0x8130" in r.getMessage()]
    assert any("node 1 (hoist)" in m for m in emcy) and any("node 2 (crowd)" in m for m in emcy)
    # Zero speed: the tripped drives give the plant no reference and it brakes to a stand.
    for _ in range(100):
        fb = cycle(link, Setpoints(10.0, 8.0, RUN))
    assert states(link) == (State.FAULT,) * 2  # running again needs a fault reset, not a heartbeat
    assert abs(fb.hoist_speed_rpm) < 20 and abs(fb.crowd_speed_rpm) < 20

    fb = cycle(link, Setpoints(0.0, 0.0, CTRL_FAULT_RESET))
    assert states(link) == (State.SWITCH_ON_DISABLED,) * 2
    assert fb.fault_code == 0 and not fb.status_word & (STATUS_FAULT | STATUS_WATCHDOG)
    fb = _run_to_speed(link, n=80)
    assert fb.hoist_speed_rpm > 500


@pytest.mark.parametrize("bad", [20.5, -0.1, float("nan"), float("inf")])
def test_an_out_of_range_setpoint_is_refused_and_nothing_is_sent(rig, bench, bad):
    link, emu, plant = bench
    _run_to_speed(link, n=5)
    target = emu.hoist.target_rpm
    with pytest.raises(CanopenRangeError, match=r"hoist setpoint .* outside 0-20 mA"):
        link.write(Setpoints(bad, 8.0, RUN))
    with pytest.raises(CanopenRangeError, match="crowd setpoint"):
        link.write(Setpoints(10.0, bad, RUN))
    link.heartbeat()
    fb = link.read()
    assert emu.hoist.target_rpm == target and fb.status_word & STATUS_RUNNING


def test_the_rigs_runner_streams_a_profile_over_canopen(rig, bench):
    link, emu, plant = bench
    assert link.lockstep  # emulated drives step on SYNC: the runner may go as fast as it can
    dt = rig.plc.cycle_s
    t = np.arange(0.0, 2.0 + dt / 2, dt)
    ramp = np.clip(np.minimum(t / 0.5, (2.0 - t) / 0.5), 0.0, 1.0)
    h_rpm, c_rpm = 900.0 * ramp, 600.0 * ramp
    cols = {
        "time_s": t,
        "hoist_setpoint_mA": rpm_to_mA(h_rpm, rig.signal.hoist_full_scale_rpm, rig.signal),
        "crowd_setpoint_mA": rpm_to_mA(c_rpm, rig.signal.crowd_full_scale_rpm, rig.signal),
        "hoist_speed_rpm": h_rpm, "crowd_speed_rpm": c_rpm,
        "hoist_force_N": np.zeros_like(t), "crowd_force_N": np.zeros_like(t),
    }
    profile = SetpointProfile(cols, dt)

    class Feedbacks:  # collects what the runner records
        def __init__(self):
            self.rows = []

        def feedback(self, log_ns, **row):
            self.rows.append(row)

        def setpoint(self, *a, **k): ...
        def timing(self, *a, **k): ...
        def event(self, *a, **k): ...

    rec = Feedbacks()
    result = Runner(link, profile, cycle_s=dt, realtime=False, settle_s=0.5, recorder=rec,
                    watchdog_s=rig.plc.watchdog_s, progress=False).run()
    assert result.outcome == FINISHED, result.message
    speed = np.array([r["hoist_speed_rpm"] for r in rec.rows])
    ts = np.array([r["t_s"] for r in rec.rows])
    planned = np.interp(ts, t, h_rpm, right=0.0)
    # The drive follows the plan (a lag of a few cycles through ramp, filter and PI loop, and
    # the PI loop's overshoot at the end of the ramp).
    assert 0.95 * 900.0 < np.max(speed) < 1.10 * 900.0
    assert np.sqrt(np.mean((speed - planned) ** 2)) < 0.1 * 900.0
    # The runner's safe stop left both drives at rest with their power stages off.
    assert states(link) == (State.SWITCH_ON_DISABLED,) * 2
    assert abs(emu.hoist.speed_rpm) < 20


def test_emulate_option_brings_its_own_drives_and_plant(rig, fmu_path):
    channel = f"test-emulate-{time.monotonic_ns()}"
    link = open_link(f"canopen://virtual/{channel}?emulate=1", rig, surface=None, start_yz_m=None,
                     fmu_path=fmu_path)
    with link:
        fb = _run_to_speed(link, n=80)
        assert fb.hoist_speed_rpm > 500
    # Closed: the emulated drives left the bus with the link; nobody answers on the channel now.
    with pytest.raises(LinkTimeout):
        open_link(f"canopen://virtual/{channel}?timeout=0.05", rig).open()


def test_emulated_drives_at_the_runners_cycle_take_dw_dt_over_that_cycle(rig, fmu_path):
    # ?emulate=1 with a runner cycle of twice plc.cycle_s: each SYNC steps the plant 20 ms, so the
    # acceleration behind the force estimate is the speed change over 20 ms, not over plc.cycle_s.
    cycle_s = 2 * rig.plc.cycle_s
    channel = f"test-emulate-cycle-{time.monotonic_ns()}"
    link = open_link(f"canopen://virtual/{channel}?emulate=1", rig, fmu_path=fmu_path, cycle_s=cycle_s)
    with link:
        for cw in (CTRL_ENABLE, CTRL_ENABLE, RUN):
            cycle(link, Setpoints(0.0, 0.0, cw))
        samples = [cycle(link, Setpoints(12.0, 10.0, RUN)) for _ in range(30)]
    speed = np.array([fb.hoist_speed_rpm for fb in samples])
    accel = np.array([fb.extra["hoist_accel_rad_s2"] for fb in samples])
    expected = np.diff(speed) * (2.0 * np.pi / 60.0) / cycle_s
    assert np.max(np.abs(expected)) > 10.0  # the motor is accelerating
    np.testing.assert_allclose(accel[1:], expected, rtol=1e-9, atol=1e-9)


def test_a_drive_without_the_bench_objects_runs_on_standard_objects_only(rig, fmu_path, tmp_path, caplog):
    # A third-party drive: 0x2100-0x2102 cannot be mapped (here: the EDS says so, and the drive
    # refuses the mapping entry with SDO abort 0x06040041 as CiA 301 has it).
    from plc_interface.cia402 import eds_path

    text = open(eds_path()).read()
    for index in ("2100", "2101", "2102"):
        head = f"[{index}]\n"
        start = text.index(head)
        end = text.index("PDOMapping=1", start)
        text = text[:end] + "PDOMapping=0" + text[end + len("PDOMapping=1"):]
    eds = tmp_path / "third_party.eds"
    eds.write_text(text)
    channel = f"test-basic-{time.monotonic_ns()}"
    with ShovelPlant(fmu_path, rig, step_s=rig.plc.cycle_s) as plant:
        with EmulatedDrives(rig, plant, channel=channel, eds=str(eds)) as emu:
            with open_link(f"canopen://virtual/{channel}", rig) as link:
                assert link.basic == {"hoist": True, "crowd": True}
                assert any("refuses to map 0x2100" in r.getMessage() for r in caplog.records)
                counters = []
                for _ in range(80):
                    fb = cycle(link, Setpoints(10.0, 8.0, RUN))
                    counters.append(fb.cycle_counter)
                assert fb.status_word & STATUS_RUNNING and fb.hoist_speed_rpm > 500
                assert fb.heartbeat_echo == 0  # nothing to echo: reported as 0, not invented
                assert np.all(np.diff(counters) == 1)  # SYNCs answered, for the runner's liveness check
                emu.outputs()  # waits for the step of the last SYNC to finish
                assert emu.hoist.sync_count == 80  # one plant step per SYNC


def test_hil_emulate_drives_starts_reports_and_stops_on_sigterm(fmu_path):
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "hil", "emulate-drives", "--interface", "virtual",
                             "--channel", f"cli-{time.monotonic_ns()}", "--hoist-node", "3", "--crowd-node", "4",
                             "--fmu", str(fmu_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        banner = proc.stdout.readline()
        assert "emulated CiA 402 drives on virtual/cli-" in banner and "hoist node 3, crowd node 4" in banner
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "stopped after 0 SYNCs" in out
    assert "reaches only this process" in err  # the virtual bus warning


def test_hil_emulate_drives_reports_an_unknown_interface(fmu_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "hil", "emulate-drives", "--interface", "no-such-can",
                        "--fmu", str(fmu_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "cannot open CAN interface no-such-can/can0" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("nodes, message", [
    (("5", "5"), "must differ (both 5)"),
    (("0", "2"), "--hoist-node 0 is not a CANopen node id"),
    (("1", "128"), "--crowd-node 128 is not a CANopen node id"),
])
def test_hil_emulate_drives_refuses_bad_node_ids(nodes, message, capsys):
    from hil.cli import main

    assert main(["emulate-drives", "--interface", "virtual", "--hoist-node", nodes[0],
                 "--crowd-node", nodes[1]]) == 2
    assert message in capsys.readouterr().err


def test_the_runner_in_real_time_over_canopen(rig, bench):
    link, emu, plant = bench
    dt = rig.plc.cycle_s
    t = np.arange(0.0, 0.5 + dt / 2, dt)
    h_rpm = np.where(t > 0.1, 600.0, 0.0)
    cols = {
        "time_s": t,
        "hoist_setpoint_mA": rpm_to_mA(h_rpm, rig.signal.hoist_full_scale_rpm, rig.signal),
        "crowd_setpoint_mA": np.zeros_like(t),
        "hoist_speed_rpm": h_rpm, "crowd_speed_rpm": np.zeros_like(t),
        "hoist_force_N": np.zeros_like(t), "crowd_force_N": np.zeros_like(t),
    }
    t0 = time.monotonic()
    result = Runner(link, SetpointProfile(cols, dt), cycle_s=dt, realtime=True, settle_s=0.0,
                    watchdog_s=rig.plc.watchdog_s, progress=False).run()
    wall = time.monotonic() - t0
    # Paced on the wall clock: the drives' cycle counter moves every cycle, so the runner's
    # liveness check (a counter frozen for longer than the watchdog) never fires.
    assert result.outcome == FINISHED, result.message
    assert result.cycles == len(t)
    assert wall >= 0.5
    assert emu.hoist.sync_count >= len(t)


def test_a_real_time_link_takes_dw_dt_over_the_measured_sync_interval(rig, fmu_path):
    # lockstep=0, as on a real bus: the link cannot count plant steps, it times its SYNCs.
    channel = f"test-rt-{time.monotonic_ns()}"
    with ShovelPlant(fmu_path, rig, step_s=rig.plc.cycle_s) as plant:
        with EmulatedDrives(rig, plant, channel=channel) as emu:
            with open_link(f"canopen://virtual/{channel}?lockstep=0", rig) as link:
                assert not link.lockstep
                for cw in (CTRL_ENABLE, CTRL_ENABLE):
                    cycle(link, Setpoints(0.0, 0.0, cw))
                forces, rope = [], [emu.outputs()["hoist_force_N"]]
                due = time.monotonic()
                for _ in range(30):  # paced at the rig's cycle, as the runner does in real time
                    due += rig.plc.cycle_s
                    time.sleep(max(0.0, due - time.monotonic()))
                    fb = cycle(link, Setpoints(12.0, 0.0, RUN))
                    forces.append((fb.hoist_force_N, fb.extra["hoist_force_statics_N"]))
                    rope.append(emu.outputs()["hoist_force_N"])
    est, statics = np.array(forces).T
    rope = np.array(rope[:30])
    assert np.sqrt(np.mean((est - rope) ** 2)) < 0.5 * np.sqrt(np.mean((statics - rope) ** 2))


def test_emulated_drives_that_fail_to_start_release_their_bus(rig, monkeypatch):
    import can.interfaces.virtual as virtual

    from plc_interface.cia402_drive import Cia402Drive

    def broken(self):
        raise ValueError("bad PDO configuration in the EDS")

    monkeypatch.setattr(Cia402Drive, "load_pdo_config", broken)
    channel = f"test-start-fails-{time.monotonic_ns()}"
    emu = EmulatedDrives(rig, plant=None, channel=channel)
    with pytest.raises(ValueError, match="bad PDO configuration"):
        emu.start()
    assert channel not in virtual.channels  # the bus was shut down, not left open
