"""The project's Modbus TCP client against the emulated PLC (in-process, real FMU plant) on
127.0.0.1, and its errors: device absent, timeout, exception responses, wrong unit id,
out-of-range values, connection lost and the reconnect policy, the watchdog over the wire."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymodbus.client import ModbusTcpClient

from hil.cli import main
from hil.rig import load_rig, parse_rig
from plc_interface.emulated_plc import EmulatedPLC, EmulatedPlcError
from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory
from plc_interface.link import (
    CTRL_ENABLE,
    CTRL_FAULT_RESET,
    CTRL_RUN,
    STATUS_FAULT,
    STATUS_READY,
    STATUS_RUNNING,
    STATUS_STOPPED,
    STATUS_WATCHDOG,
    LinkLost,
    LinkTimeout,
    Setpoints,
    Status,
    open_link,
)
from plc_interface.modbus_link import OPEN_TIMEOUT_S, LinkUnreachable, ModbusExceptionError, WrongUnitId
from plc_interface.plc_logic import FaultCode
from plc_interface.regmap import SetpointOutOfRange

RIG = load_rig()
RUN = CTRL_ENABLE | CTRL_RUN


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_plc(fmu_path, port=0, rig=RIG):
    factory = fmu_plant_factory(rig, str(fmu_path), None, None)
    return EmulatedPLC(rig, factory, port=port, plant_fault_mask=fmu_fault_mask()).start()


@pytest.fixture
def plc(fmu_path):
    p = start_plc(fmu_path)
    yield p
    p.stop()


def run_cycles(link, sp, seconds, heartbeat=True):
    """Cycle at about the PLC's 10 ms for `seconds` of wall time; return the last feedback."""
    end = time.monotonic() + seconds
    fb = None
    while time.monotonic() < end:
        link.write(sp)
        if heartbeat:
            link.heartbeat()
        fb = link.read()
        time.sleep(0.01)
    return fb


def run_until(link, sp, pred, timeout_s=5.0, heartbeat=True):
    """Cycle until pred(feedback) holds (the PLC scans on its own clock; a loaded machine delays
    it); fails after timeout_s."""
    end = time.monotonic() + timeout_s
    while True:
        fb = run_cycles(link, sp, 0.02, heartbeat)
        if pred(fb):
            return fb
        assert time.monotonic() < end, f"condition not reached in {timeout_s} s: {fb}"


def test_write_read_round_trip_against_the_emulated_plc(plc):
    with open_link(plc.url, RIG) as link:
        fb = link.read()
        # not enabled yet: stopped, and not ready until the PLC has taken the enable
        assert fb.status_word & STATUS_STOPPED and not fb.status_word & STATUS_READY and fb.fault_code == 0
        c0 = fb.cycle_counter
        run_until(link, Setpoints(0.0, 0.0, CTRL_ENABLE), lambda fb: fb.status_word & STATUS_READY)
        target = 8.0 / 20.0 * RIG.signal.hoist_full_scale_rpm
        fb = run_until(link, Setpoints(8.0, 4.0, RUN), lambda fb: abs(fb.hoist_speed_rpm - target) < 0.02 * target
                       and fb.crowd_speed_rpm > 0.9 * 4.0 / 20.0 * RIG.signal.crowd_full_scale_rpm)
        fb = run_cycles(link, Setpoints(8.0, 4.0, RUN), 0.3)  # and it stays there
        assert fb.status_word == STATUS_READY | STATUS_RUNNING | Status.REMOTE
        assert fb.hoist_speed_rpm == pytest.approx(8.0 / 20.0 * RIG.signal.hoist_full_scale_rpm, rel=0.05)
        assert fb.crowd_speed_rpm == pytest.approx(4.0 / 20.0 * RIG.signal.crowd_full_scale_rpm, rel=0.05)
        # The heartbeat rides in the next write, and the PLC echoes it at its next scan.
        assert link._heartbeat - fb.heartbeat_echo in (1, 2)
        assert (fb.cycle_counter - c0) % 65536 >= 30  # the PLC scans on its own clock (0.3 s alone)
        assert {"teeth_y_m", "volume_m3", "fill_factor"} <= set(fb.extra)
        assert link.last_write_rtt_s > 0 and link.last_read_rtt_s > 0
        sp, hb = link.read_holding()
        assert sp == Setpoints(8.0, 4.0, RUN) and hb == link._heartbeat - 1
        assert plc.last_scan.hoist_output_mA == 8.0


def test_watchdog_trips_over_modbus_and_a_fault_reset_clears_it(plc):
    with open_link(plc.url, RIG) as link:
        run_until(link, Setpoints(8.0, 0.0, RUN), lambda fb: fb.status_word & STATUS_RUNNING)
        t0 = time.monotonic()
        fb = run_until(link, Setpoints(8.0, 0.0, RUN), lambda fb: fb.status_word & STATUS_WATCHDOG,
                       heartbeat=False)  # heartbeat frozen
        assert time.monotonic() - t0 >= RIG.plc.watchdog_s  # not before the watchdog time
        assert fb.status_word & STATUS_FAULT
        assert main(["link", "check", plc.url]) == 1  # a check against a faulted PLC fails
        assert fb.fault_code == FaultCode.WATCHDOG and not fb.status_word & STATUS_RUNNING
        assert plc.last_scan.hoist_output_mA == 0.0  # the setpoints went to zero
        fb = run_cycles(link, Setpoints(8.0, 0.0, RUN), 0.1)  # heartbeat back: still latched
        assert fb.fault_code == FaultCode.WATCHDOG
        fb = run_until(link, Setpoints(0.0, 0.0, CTRL_FAULT_RESET), lambda fb: fb.fault_code == 0)
        assert not fb.status_word & (STATUS_WATCHDOG | STATUS_READY)  # cleared; ready once enabled again
        run_until(link, Setpoints(8.0, 0.0, RUN), lambda fb: fb.status_word & STATUS_RUNNING)


def test_device_absent_at_connect():
    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(LinkUnreachable, match=f"127.0.0.1:{port}.*cannot connect.*refused"):
        open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=0.3", RIG).open()
    assert time.monotonic() - t0 < 2.0


def test_a_device_that_never_answers_times_out():
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        port = srv.getsockname()[1]
        held = []
        threading.Thread(target=lambda: held.append(srv.accept()), daemon=True).start()
        link = open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=0.2", RIG)
        t0 = time.monotonic()
        # The open's requests have their own allowance (OPEN_TIMEOUT_S, before any watchdog runs).
        with pytest.raises(LinkTimeout, match=f"no answer within {OPEN_TIMEOUT_S} s"):
            link.open()
        assert time.monotonic() - t0 < OPEN_TIMEOUT_S * (RIG.plc.retries + 1) + 1.5
        link.close()
        for conn, _ in held:
            conn.close()


def test_wrong_unit_id_is_named(plc):
    with pytest.raises(WrongUnitId, match="unit 7.*exception 11.*unit_id"):
        open_link(plc.url.replace("unit=1", "unit=7"), RIG).open()


def test_core_registers_the_plc_does_not_serve_give_exception_2_with_a_hint(plc):
    rig = parse_rig("[registers]\ncycle_counter = 40\n", "bench.toml")  # not served by the PLC
    with pytest.raises(ModbusExceptionError, match="exception 2 .illegal data address.*registers. map") as info:
        open_link(plc.url, rig).open()
    assert info.value.code == 2


def test_extras_the_plc_does_not_serve_are_dropped_once_at_open_and_said(plc):
    more = list(RIG.registers.extra_inputs) + ["hoist_torque_Nm"]  # one more than the emulated PLC serves
    rig = parse_rig(f"[registers]\nextra_inputs = {more!r}\n".replace("'", '"'), "bench.toml")
    with open_link(plc.url, rig) as link:
        fb = link.read()
        assert fb.extra == {} and fb.cycle_counter > 0
        assert len(link.notices) == 1 and "input registers 12..25" in link.notices[0]
        assert "exception 2" in link.notices[0] and "hoist_torque_Nm" in link.notices[0]
    with open_link(plc.url, RIG) as link:  # the extras it serves are read
        assert link.notices == [] and set(link.read().extra) == set(RIG.registers.extra_inputs)


def test_out_of_range_setpoints_refused_by_the_link_and_by_the_plc(plc):
    with open_link(plc.url, RIG) as link:
        link.write(Setpoints(5.0, 6.0, 0))
        with pytest.raises(SetpointOutOfRange, match="hoist setpoint 30.0 mA"):
            link.write(Setpoints(30.0, 0.0, RUN))
        # Another client writes 30 mA anyway: the PLC answers exception 3 and keeps the old value.
        raw = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=1)
        assert raw.connect()
        rr = raw.write_registers(0, [30000], device_id=1)
        raw.close()
        assert rr.isError() and rr.exception_code == 3
        assert link.read_holding()[0] == Setpoints(5.0, 6.0, 0)


def test_connection_lost_then_one_reconnect_when_the_plc_comes_back(fmu_path):
    plc = start_plc(fmu_path)
    port = plc.address[1]
    link = open_link(plc.url, RIG)
    link.open()
    try:
        plc.stop()
        with pytest.raises(LinkLost, match="connection lost and one reconnect failed"):
            link.read()
        plc = start_plc(fmu_path, port=port)  # the PLC is back on the same port
        fb = link.read()  # the next request reconnects transparently
        assert fb.fault_code == 0 and link.reconnects >= 1
    finally:
        link.close()
        plc.stop()


def test_a_port_in_use_is_a_clear_error(plc, fmu_path):
    with pytest.raises(EmulatedPlcError, match="port in use"):
        start_plc(fmu_path, port=plc.address[1])


def test_a_heartbeat_without_a_write_goes_out_on_its_own(plc):
    with open_link(plc.url, RIG) as link:
        link.write(Setpoints(1.0, 2.0, 0))
        assert link.read_holding()[1] == 0
        hb = link.heartbeat()  # rides in the next write
        assert link.read_holding()[1] == 0
        hb = link.heartbeat()  # no write since the last heartbeat: sent now
        assert link.read_holding() == (Setpoints(1.0, 2.0, 0), hb)


def test_coils_discrete_inputs_and_undefined_registers_give_exception_2(plc):
    # docs/registers.md: the map defines no coils or discrete inputs; every undefined address is
    # exception 2. Coil 0 and discrete input 0 used to answer reads and accept writes.
    raw = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=1)
    assert raw.connect()
    try:
        answers = {
            "read coil 0": raw.read_coils(0, count=1, device_id=1),
            "read discrete input 0": raw.read_discrete_inputs(0, count=1, device_id=1),
            "write coil 0": raw.write_coil(0, True, device_id=1),
            "write coils 0-1": raw.write_coils(0, [True, False], device_id=1),
            "read holding 4": raw.read_holding_registers(4, count=1, device_id=1),
            "write holding 4": raw.write_register(4, 1, device_id=1),
            "read input 24": raw.read_input_registers(24, count=1, device_id=1),
        }
        for what, rr in answers.items():
            assert rr.isError() and rr.exception_code == 2, what
        assert raw.read_coils(0, count=1, device_id=1).isError()  # the write above changed nothing
        ok = raw.read_holding_registers(0, count=4, device_id=1)
        assert not ok.isError() and len(ok.registers) == 4  # the map itself still answers
    finally:
        raw.close()
