"""The emulated PLC's range check, register by register, through every write function code.

A real Modbus TCP server (the emulated PLC in front of a plant that only records, so it starts
in milliseconds) and an independent client framing MBAP by hand: for any value, any holding
register and FC6, FC16, FC22 (mask write) and FC23 (read/write), a setpoint above the rig's
limit is refused with exception 3 and leaves the register as it was, anything else is stored
and reads back. Multi-register writes are all or nothing. The same check in counts and with a
lower plc.setpoint_max_mA. Tests/test_plc_writes_and_access.py runs the same paths in front of
the real FMU.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from modbus_raw import RawModbus, StillPlant, raw_write

from hil.rig import load_rig, parse_rig
from plc_interface.emulated_plc import EmulatedPLC

RIG = load_rig()
REG = RIG.registers
HOLDING = {"hoist_setpoint_uA": REG.hoist_setpoint_uA, "crowd_setpoint_uA": REG.crowd_setpoint_uA,
           "control_word": REG.control_word, "heartbeat": REG.heartbeat}
SETPOINTS = ("hoist_setpoint_uA", "crowd_setpoint_uA")
FCS = (6, 16, 22, 23)
HEALTH = [HealthCheck.function_scoped_fixture, HealthCheck.too_slow]


def served(rig):
    plc = EmulatedPLC(rig, StillPlant).start()
    client = RawModbus(plc.address, unit=rig.plc.unit_id)
    return plc, client


@pytest.fixture(scope="module")
def default_plc():
    plc, client = served(RIG)
    yield plc, client, round(RIG.plc.setpoint_max_mA * 1000)  # 24000 µA
    client.close()
    plc.stop()


@pytest.fixture(scope="module")
def counts_plc():
    # Counts, and a lower limit than the wire could carry: the check follows the rig.
    rig = parse_rig('[registers]\nsetpoint_unit = "counts"\n', "counts.toml")
    plc, client = served(rig)
    yield plc, client, rig.signal.counts_full_scale
    client.close()
    plc.stop()


@pytest.fixture(scope="module")
def low_limit_plc():
    rig = parse_rig("[plc]\nsetpoint_max_mA = 20.5\n", "low.toml")
    plc, client = served(rig)
    yield plc, client, 20500
    client.close()
    plc.stop()


def values(limit: int):
    # The boundaries the check is about, and any other 16-bit value.
    return st.one_of(st.sampled_from([0, 1, limit - 1, limit, limit + 1, 0x8000, 0xFFFF]), st.integers(0, 0xFFFF))


def check_one(client: RawModbus, limit: int, fc: int, name: str, value: int) -> None:
    address = HOLDING[name]
    assert client.write_single(address, 1234)[0] == 6
    answer = raw_write(client, fc, address, value)
    if name in SETPOINTS and value > limit:
        assert answer == ("exception", 3), f"FC{fc} {name} = {value} (limit {limit}) was not refused"
        assert client.read_holding(address, 1) == [1234], f"FC{fc} {name} = {value} changed the register"
    else:
        assert answer[0] == fc, f"FC{fc} {name} = {value} (limit {limit}) was refused: {answer}"
        assert client.read_holding(address, 1) == [value]


@settings(max_examples=120, deadline=None, suppress_health_check=HEALTH)
@given(fc=st.sampled_from(FCS), name=st.sampled_from(sorted(HOLDING)), data=st.data())
def test_each_holding_register_through_each_write_code_stores_exactly_the_legal_values(default_plc, fc, name, data):
    _plc, client, limit = default_plc
    check_one(client, limit, fc, name, data.draw(values(limit)))


@pytest.mark.parametrize("fc", FCS)
@pytest.mark.parametrize("name", SETPOINTS)
@pytest.mark.parametrize("which", ["counts_plc", "low_limit_plc"])
def test_the_limit_is_the_rigs_exactly_in_counts_and_in_microamps(request, which, fc, name):
    _plc, client, limit = request.getfixturevalue(which)
    for value in (limit, limit + 1, 0xFFFF, 0):
        check_one(client, limit, fc, name, value)


@settings(max_examples=60, deadline=None, suppress_health_check=HEALTH)
@given(fc=st.sampled_from((16, 23)), data=st.data())
def test_a_multi_register_write_is_refused_whole_if_any_setpoint_in_it_is_out_of_range(default_plc, fc, data):
    _plc, client, limit = default_plc
    start = min(HOLDING.values())
    n = len(HOLDING)  # the four holding registers are contiguous in the default map
    new = data.draw(st.lists(values(limit), min_size=n, max_size=n))
    client.request(bytes([16]) + start.to_bytes(2, "big") + n.to_bytes(2, "big") + bytes([2 * n])
                   + b"".join(v.to_bytes(2, "big") for v in [11, 22, 33, 44]))
    old = client.read_holding(start, n)
    if fc == 16:
        answer = client.write_multiple(start, new)
    else:
        answer = client.read_write(start, n, start, new)
    bad = any(new[a - start] > limit for a in (REG.hoist_setpoint_uA, REG.crowd_setpoint_uA))
    if bad:
        assert answer == ("exception", 3)
        assert client.read_holding(start, n) == old  # nothing of it stored
    else:
        assert answer[0] == fc
        assert client.read_holding(start, n) == new


def test_coils_and_discrete_inputs_are_not_in_the_map(default_plc):
    _plc, client, _limit = default_plc
    for pdu in (bytes([1, 0, 0, 0, 1]), bytes([2, 0, 0, 0, 1]), bytes([5, 0, 0, 0xFF, 0]),
                bytes([15, 0, 0, 0, 1, 1, 1])):
        assert client.request(pdu) == ("exception", 2), f"FC{pdu[0]}"
    assert client.request(bytes([4, 0, 0, 0, 2]))[0] == 4  # the feedback is in the input registers


def test_with_feedback_in_holding_registers_the_input_table_is_refused():
    rig = load_rig("preset:s7-mb-server")
    assert rig.registers.feedback_table == "holding"
    plc, client = served(rig)
    try:
        assert client.request(bytes([4, 0, 0, 0, 2])) == ("exception", 2)
        status = rig.registers.status_word
        assert client.request(bytes([3]) + status.to_bytes(2, "big") + bytes([0, 1]))[0] == 3
        full = rig.signal.counts_full_scale  # S7 counts: 27648 = 20 mA
        assert client.write_single(rig.registers.crowd_setpoint_uA, full + 1) == ("exception", 3)
        assert client.write_single(rig.registers.crowd_setpoint_uA, full)[0] == 6
    finally:
        client.close()
        plc.stop()
