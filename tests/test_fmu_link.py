"""The `fmu:` link: the real FMU plant in-process behind the PLC logic, lock-step."""

from __future__ import annotations

import json

import pytest

from hil.cli import main
from hil.rig import load_rig
from planner import signal as sig
from plc_interface.link import (
    CTRL_ENABLE,
    CTRL_FAULT_RESET,
    CTRL_RUN,
    STATUS_FAULT,
    STATUS_READY,
    STATUS_RUNNING,
    STATUS_STOPPED,
    STATUS_WATCHDOG,
    LinkError,
    Setpoints,
    Status,
    open_link,
)
from plc_interface.plc_logic import FaultCode
from plc_interface.regmap import SetpointOutOfRange

RIG = load_rig()
RUN = CTRL_ENABLE | CTRL_RUN


def cycle(link, sp):
    link.write(sp)
    link.heartbeat()
    return link.read()


@pytest.fixture
def link(fmu_path):
    with open_link(f"fmu:{fmu_path}", RIG, surface=None, start_yz_m=(2.3, 0.05)) as lk:
        yield lk


def test_one_write_and_read_is_one_scan_and_one_plant_step(link):
    assert link.lockstep
    counters = [cycle(link, Setpoints(0.0, 0.0, CTRL_ENABLE)).cycle_counter for _ in range(5)]
    assert counters == [1, 2, 3, 4, 5]
    assert link.plant.time_s == pytest.approx(5 * RIG.plc.cycle_s)


def test_running_at_a_constant_reference_reaches_the_scaled_speed(link):
    hoist_mA, crowd_mA = 8.0, 4.0
    for _ in range(3):
        cycle(link, Setpoints(0.0, 0.0, CTRL_ENABLE))
    for _ in range(150):  # 1.5 s of plant time
        fb = cycle(link, Setpoints(hoist_mA, crowd_mA, RUN))
    assert fb.status_word == STATUS_READY | STATUS_RUNNING | Status.REMOTE and fb.fault_code == 0
    expected_h = float(sig.mA_to_rpm(hoist_mA, RIG.signal.hoist_full_scale_rpm, RIG.signal))
    expected_c = float(sig.mA_to_rpm(crowd_mA, RIG.signal.crowd_full_scale_rpm, RIG.signal))
    assert fb.hoist_speed_rpm == pytest.approx(expected_h, rel=0.03)
    assert fb.crowd_speed_rpm == pytest.approx(expected_c, rel=0.03)
    assert fb.heartbeat_echo == link._heartbeat
    # The plant's other outputs ride along in extra.
    for name in ("teeth_y_m", "teeth_z_m", "volume_m3", "fill_factor", "hoist_energy_J", "hoist_torque_Nm"):
        assert name in fb.extra
    assert fb.extra["hoist_energy_J"] > 0


def test_stop_zeroes_the_references_and_the_drives_come_to_rest(link):
    for _ in range(100):
        fb = cycle(link, Setpoints(10.0, 0.0, RUN))
    assert fb.hoist_speed_rpm > 500
    link.stop()
    for _ in range(150):
        fb = cycle(link, Setpoints(10.0, 0.0, 0))  # enable clear: references ignored
    assert fb.status_word & STATUS_STOPPED and not fb.status_word & STATUS_RUNNING
    assert abs(fb.hoist_speed_rpm) < 5.0


def test_watchdog_trips_on_simulated_time_and_resets(link):
    n_trip = int(round(RIG.plc.watchdog_s / RIG.plc.cycle_s))
    cycle(link, Setpoints(10.0, 0.0, RUN))
    statuses = []
    for _ in range(n_trip + 3):  # writes and reads, no heartbeat
        link.write(Setpoints(10.0, 0.0, RUN))
        statuses.append(link.read())
    first = next(i for i, fb in enumerate(statuses) if fb.status_word & STATUS_WATCHDOG)
    assert first in (n_trip - 1, n_trip, n_trip + 1)  # watchdog_s of simulated time, one scan resolution
    fb = statuses[-1]
    assert fb.fault_code == FaultCode.WATCHDOG and fb.status_word & STATUS_FAULT
    assert fb.extra["hoist_reference_rpm"] == 0.0  # setpoints went to zero
    fb = cycle(link, Setpoints(0.0, 0.0, CTRL_FAULT_RESET))
    # cleared, and not ready until enabled again: the reset alone does not enable
    assert fb.fault_code == 0 and fb.status_word & STATUS_STOPPED and not fb.status_word & STATUS_READY
    assert cycle(link, Setpoints(10.0, 0.0, RUN)).status_word & STATUS_RUNNING


def test_out_of_range_setpoints_are_refused(link):
    with pytest.raises(SetpointOutOfRange):
        link.write(Setpoints(25.0, 0.0, RUN))


def test_missing_fmu_is_a_clear_link_error(tmp_path):
    with pytest.raises(LinkError, match="FMU not found"):
        open_link(f"fmu:{tmp_path / 'none.fmu'}", RIG).open()


def test_link_check_cli_on_fmu(fmu_path, capsys):
    assert main(["link", "check", f"fmu:{fmu_path}", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["status"] == ["stopped", "remote"] and report["fault"] == "none"  # not enabled: not ready
    assert report["cycle_counter"] == 1 and "teeth_y_m" in report["extra"]
    assert main(["link", "check", f"fmu:{fmu_path}"]) == 0
    out = capsys.readouterr().out
    assert "status word   0x0060  (stopped, remote)" in out


def test_emulate_plc_takes_surface_and_start_pose_from_files(tmp_path):
    import argparse

    import numpy as np

    from hil.commands.emulate_plc import EmulateArgsError, plan_inputs
    from planner.surface import Surface

    surf = Surface(np.array([0.5, 0.1, -0.2]), 1.0, 2.0, 3.0, 1.5)
    (tmp_path / "surface.json").write_text(json.dumps(surf.to_dict()))
    (tmp_path / "plan.json").write_text(json.dumps({"surface": surf.to_dict(), "start": {"y_m": 2.4, "z_m": 0.1}}))
    (tmp_path / "bad.json").write_text("{}")

    def ns(**kw):
        base = dict(plan=None, surface=None, start_y=None, start_z=None)
        return argparse.Namespace(**(base | kw))

    s, start = plan_inputs(ns(surface=str(tmp_path / "surface.json"), start_y=2.5, start_z=0.0))
    assert s.to_dict() == surf.to_dict() and start == (2.5, 0.0)
    s, start = plan_inputs(ns(plan=str(tmp_path / "plan.json")))
    assert s.to_dict() == surf.to_dict() and start == (2.4, 0.1)
    assert plan_inputs(ns()) == (None, None)
    with pytest.raises(EmulateArgsError, match="both --start-y and --start-z"):
        plan_inputs(ns(start_y=1.0))
    with pytest.raises(EmulateArgsError, match="no surface and start pose"):
        plan_inputs(ns(plan=str(tmp_path / "bad.json")))
    with pytest.raises(EmulateArgsError, match="not found"):
        plan_inputs(ns(surface=str(tmp_path / "none.json")))


def test_the_plants_geometry_fault_becomes_a_plc_plant_fault(link):
    from fmu.plant import GEOMETRY_FAULT

    for _ in range(3000):  # full speed on both drives drives the dipper out of its envelope
        fb = cycle(link, Setpoints(20.0, 20.0, RUN))
        if fb.fault_code:
            break
    assert fb.fault_code == FaultCode.PLANT and fb.status_word & STATUS_FAULT
    assert int(fb.extra["plant_status_word"]) & GEOMETRY_FAULT
    assert not fb.status_word & STATUS_RUNNING


def test_the_scan_follows_the_runners_cycle(fmu_path):
    with open_link(f"fmu:{fmu_path}", RIG, cycle_s=0.005) as lk:
        for _ in range(4):
            cycle(lk, Setpoints(0.0, 0.0, CTRL_ENABLE))
        assert lk.plant.time_s == pytest.approx(0.020)


def test_link_check_json_reports_a_register_without_a_number_as_null(capsys):
    from plc_interface.link import Feedback, Link, register_link

    @register_link("test-nan-device")
    class NanDevice(Link):  # a PLC whose float32 registers still hold 0xFFFF 0xFFFF
        @classmethod
        def from_url(cls, url, rig, **kw):
            return cls()

        def open(self): ...
        def close(self): ...
        def write(self, setpoints): ...

        def read(self):
            nan = float("nan")
            return Feedback(nan, 1.0, nan, 2.0, 0x21, 0, 0, 7, extra={"teeth_y_m": nan, "volume_m3": 0.5})

    assert main(["link", "check", "test-nan-device://plc", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["hoist_speed_rpm"] is None and report["crowd_speed_rpm"] == 1.0
    assert report["extra"] == {"teeth_y_m": None, "volume_m3": 0.5}
    assert main(["link", "check", "test-nan-device://plc"]) == 0
    assert "nan rpm" in capsys.readouterr().out
