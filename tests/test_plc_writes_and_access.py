"""Every write path of the emulated PLC passes the setpoint range check (FC6, FC16, FC22 mask
write, FC23 read/write), seen from pymodbus and from an independent client that frames MBAP by
hand; and the server's guards: allow-list, one controlling client, connection limit, idle
timeout, no unauthenticated bind beyond loopback without an allow-list."""

from __future__ import annotations

import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from modbus_raw import RawModbus, raw_write
from pymodbus.client import ModbusTcpClient

from hil.rig import load_rig, parse_rig
from plc_interface.emulated_plc import EmulatedPLC, EmulatedPlcError
from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory

ROOT = Path(__file__).resolve().parents[1]
RIG = load_rig()
REG = RIG.registers
LIMIT_UA = round(RIG.plc.setpoint_max_mA * 1000)  # 24000
SETPOINT_REGISTERS = {"hoist_setpoint_uA": REG.hoist_setpoint_uA, "crowd_setpoint_uA": REG.crowd_setpoint_uA}


def start_plc(fmu_path, rig=RIG, **kw) -> EmulatedPLC:
    return EmulatedPLC(rig, fmu_plant_factory(rig, str(fmu_path), None, None), plant_fault_mask=fmu_fault_mask(),
                       **kw).start()


@pytest.fixture(scope="module")
def plc(fmu_path):
    p = start_plc(fmu_path)
    yield p
    p.stop()


def pymodbus_write(client: ModbusTcpClient, fc: int, address: int, value: int):
    if fc == 6:
        return client.write_register(address, value, device_id=1)
    if fc == 16:
        return client.write_registers(address, [value], device_id=1)
    if fc == 22:
        return client.mask_write_register(address=address, and_mask=0x0000, or_mask=value, device_id=1)
    if fc == 23:
        return client.readwrite_registers(read_address=0, read_count=4, address=address, values=[value], device_id=1)
    raise AssertionError(fc)


FCS = (6, 16, 22, 23)
BAD_VALUES = (LIMIT_UA + 1, 30000, 65535)


@pytest.mark.parametrize("fc", FCS)
@pytest.mark.parametrize("name", sorted(SETPOINT_REGISTERS))
@pytest.mark.parametrize("value", BAD_VALUES)
def test_every_write_path_refuses_an_out_of_range_setpoint_with_exception_3_raw_client(plc, fc, name, value):
    address = SETPOINT_REGISTERS[name]
    c = RawModbus(plc.address)
    try:
        assert c.write_single(address, 1234) == (6, struct.pack(">HH", address, 1234))
        assert raw_write(c, fc, address, value) == ("exception", 3), f"FC{fc} {name} = {value} was stored"
        assert c.read_holding(address, 1) == [1234]  # the old value stays
        # The same path accepts the largest legal value: the check is on the value, not the code.
        fc_back, _ = raw_write(c, fc, address, LIMIT_UA)
        assert fc_back == fc
        assert c.read_holding(address, 1) == [LIMIT_UA]
        c.write_single(address, 0)
    finally:
        c.close()


@pytest.mark.parametrize("fc", FCS)
@pytest.mark.parametrize("name", sorted(SETPOINT_REGISTERS))
def test_every_write_path_refuses_an_out_of_range_setpoint_with_exception_3_pymodbus(plc, fc, name):
    address = SETPOINT_REGISTERS[name]
    client = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=2)
    assert client.connect()
    try:
        assert not client.write_register(address, 777, device_id=1).isError()
        rr = pymodbus_write(client, fc, address, 65535)
        assert rr.isError() and rr.exception_code == 3, f"FC{fc} {name} = 65535 was stored"
        assert client.read_holding_registers(address, count=1, device_id=1).registers == [777]
        client.write_register(address, 0, device_id=1)
    finally:
        client.close()


def test_a_mask_write_that_sets_high_bits_of_a_legal_setpoint_is_refused(plc):
    # 20000 µA is legal; OR-ing bit 15 in makes 52768 µA, which must not reach the inverter.
    c = RawModbus(plc.address)
    try:
        c.write_single(REG.hoist_setpoint_uA, 20000)
        assert c.mask_write(REG.hoist_setpoint_uA, 0xFFFF & ~0x8000, 0x8000) == ("exception", 3)
        assert c.read_holding(REG.hoist_setpoint_uA, 1) == [20000]
        c.write_single(REG.hoist_setpoint_uA, 0)
    finally:
        c.close()


def test_the_range_check_follows_the_rig_limit_and_counts_unit(fmu_path):
    rig = parse_rig('[registers]\nsetpoint_unit = "counts"\n', "counts.toml")
    full = rig.signal.counts_full_scale
    p = start_plc(fmu_path, rig)
    c = RawModbus(p.address)
    try:
        assert c.mask_write(REG.crowd_setpoint_uA, 0, full)[0] == 22
        assert c.mask_write(REG.crowd_setpoint_uA, 0, full + 1) == ("exception", 3)
    finally:
        c.close()
        p.stop()


# -- access guards --------------------------------------------------------------------------------
def closed_by_server(sock: socket.socket, within_s: float) -> bool:
    sock.settimeout(within_s)
    try:
        return sock.recv(1) == b""
    except TimeoutError:
        return False
    except ConnectionResetError:
        return True


def test_an_allow_list_without_this_address_refuses_the_connection(fmu_path):
    p = start_plc(fmu_path, allow=["10.0.3.0/24"])
    try:
        s = socket.create_connection(p.address, timeout=2)
        with s:
            s.sendall(struct.pack(">HHHBBHH", 1, 0, 6, 1, 3, 0, 1))
            assert closed_by_server(s, 3.0)
        assert p.refused >= 1
    finally:
        p.stop()
    allowed = start_plc(fmu_path, allow=["127.0.0.1"])
    try:
        c = RawModbus(allowed.address)
        assert c.read_holding(0, 4) == [0, 0, 0, 0]
        c.close()
    finally:
        allowed.stop()


def test_a_second_client_is_read_only_while_the_first_controls(fmu_path):
    p = start_plc(fmu_path)
    a, b = RawModbus(p.address), RawModbus(p.address)
    try:
        assert a.write_single(REG.hoist_setpoint_uA, 5000)[0] == 6  # a takes control
        assert b.read_holding(REG.hoist_setpoint_uA, 1) == [5000]  # b may read
        for fc in FCS:
            assert raw_write(b, fc, REG.control_word, 8) == ("exception", 6), f"FC{fc} from a second client"
        assert a.read_holding(REG.control_word, 1) == [0]
        assert a.write_single(REG.control_word, 1)[0] == 6  # a still controls
        a.close()
        time.sleep(0.3)
        assert b.write_single(REG.control_word, 8)[0] == 6  # a gone: b takes over
    finally:
        a.close()
        b.close()
        p.stop()
    shared = start_plc(fmu_path, shared_control=True)
    a, b = RawModbus(shared.address), RawModbus(shared.address)
    try:
        assert a.write_single(REG.heartbeat, 1)[0] == 6
        assert b.write_single(REG.heartbeat, 2)[0] == 6
    finally:
        a.close()
        b.close()
        shared.stop()


def test_the_connection_limit_and_the_idle_timeout_are_enforced(fmu_path):
    p = start_plc(fmu_path, max_connections=2, idle_timeout_s=1.0)
    socks = []
    try:
        a, b = RawModbus(p.address), RawModbus(p.address)
        socks += [a.sock, b.sock]
        third = socket.create_connection(p.address, timeout=2)
        socks.append(third)
        assert closed_by_server(third, 3.0)  # over the limit
        assert a.read_holding(0, 1) == [0]
        # b stays silent: closed after the idle timeout; a keeps talking and stays.
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            a.read_holding(0, 1)
            time.sleep(0.2)
        assert closed_by_server(b.sock, 1.0)
        assert a.read_holding(0, 1) == [0]
        c = RawModbus(p.address)  # a slot is free again
        socks.append(c.sock)
        assert c.read_holding(0, 1) == [0]
    finally:
        for s in socks:
            s.close()
        p.stop()


def test_binding_beyond_loopback_needs_an_allow_list(fmu_path, caplog):
    factory = fmu_plant_factory(RIG, str(fmu_path), None, None)
    # With an allow-list it is accepted, loudly (constructed only: tests bind 127.0.0.1 alone).
    with caplog.at_level("WARNING", logger="plc_interface.emulated_plc"):
        EmulatedPLC(RIG, factory, host="0.0.0.0", allow=["10.0.3.7"])
    assert "binds 0.0.0.0" in caplog.text and "no authentication" in caplog.text
    with pytest.raises(EmulatedPlcError, match="binding 0.0.0.0 exposes .*--allow"):
        EmulatedPLC(RIG, factory, host="0.0.0.0")
    with pytest.raises(EmulatedPlcError, match="allow-list entry 'ten.0.0.1'"):
        EmulatedPLC(RIG, factory, allow=["ten.0.0.1"])
    p = subprocess.run([sys.executable, "-m", "hil", "emulate-plc", "--host", "0.0.0.0", "--port", "0",
                        "--fmu", str(fmu_path)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "--allow" in p.stderr
