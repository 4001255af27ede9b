"""The register codec at its edges: requests split as the Modbus PDU allows, layouts in address
order whatever order the rig lists them in, integer feedback saturating at exactly the type's
limits with the right scale per value, both word orders on every type, setpoint and control-word
limits, and maps laid out differently from the default (the codec must not lean on it).

Fast (no server): the mutation tests (docs/mutation.md) run these per mutant of
plc_interface/registers.py and plc_interface/regmap.py.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.rig import load_rig, parse_rig
from plc_interface.link import Feedback, Setpoints
from plc_interface.regmap import (
    MAX_REGISTERS_PER_READ,
    RegisterCodec,
    RegisterDecodeError,
    SetpointOutOfRange,
    _runs,
    decode_value,
    encode_value,
)

RIG = load_rig()
# Holding registers listed against their address order and with a gap; status words below the
# measured values; int16 feedback, so crowd_force_N is the last register of the input block.
SHUFFLED = parse_rig("""
[registers]
word_order = "little"
feedback_type = "int16"
feedback_scale = 10.0
force_scale = 0.5
heartbeat = 0
control_word = 1
crowd_setpoint_uA = 5
hoist_setpoint_uA = 6
status_word = 0
fault_code = 1
heartbeat_echo = 2
cycle_counter = 3
crowd_speed_rpm = 4
hoist_speed_rpm = 5
hoist_force_N = 6
crowd_force_N = 7
extra_inputs = ["volume_m3"]
extra_inputs_start = 20
""", "shuffled.toml")


# -- runs -------------------------------------------------------------------------------------------
@st.composite
def layouts(draw):
    """Non-overlapping (name, start, width) by address, with gaps or without."""
    out, addr = [], draw(st.integers(0, 5))
    for i in range(draw(st.integers(0, 12))):
        width = draw(st.integers(1, 70))
        out.append((f"r{i}", addr, width))
        addr += width + draw(st.sampled_from([0, 0, 0, 1, 7]))
    return out


@settings(max_examples=80, deadline=None)
@given(layouts())
def test_runs_cover_each_register_once_in_as_few_legal_requests_as_the_gaps_allow(layout):
    runs = _runs(layout)
    wanted = [a for _n, s, w in layout for a in range(s, s + w)]
    assert [a for s, c in runs for a in range(s, s + c)] == wanted  # each register once, in order
    assert all(1 <= c <= MAX_REGISTERS_PER_READ for _s, c in runs)
    starts = {s for _n, s, _w in layout}
    for (s1, c1), (s2, _c2) in zip(runs, runs[1:], strict=False):
        assert s2 in starts  # a run never splits a value
        if s1 + c1 == s2:  # contiguous: split only because merging would exceed the PDU limit
            nxt = next(w for _n, s, w in layout if s == s2)
            assert c1 + nxt > MAX_REGISTERS_PER_READ


def test_a_run_of_exactly_125_registers_is_one_request():
    assert _runs([("a", 0, 100), ("b", 100, 25), ("c", 125, 1)]) == [(0, 125), (125, 1)]
    assert _runs([]) == []


def test_layouts_are_in_address_order_whatever_order_the_rig_lists_them():
    r = SHUFFLED.registers
    assert r.holding_layout() == [("heartbeat", 0, 1), ("control_word", 1, 1), ("crowd_setpoint_uA", 5, 1),
                                  ("hoist_setpoint_uA", 6, 1)]
    assert [n for n, _a, _w in r.core_feedback_layout()] == [
        "status_word", "fault_code", "heartbeat_echo", "cycle_counter", "crowd_speed_rpm", "hoist_speed_rpm",
        "hoist_force_N", "crowd_force_N"]
    assert r.input_layout()[-1] == ("volume_m3", 20, 2) and r.input_layout()[0] == ("status_word", 0, 1)
    codec = RegisterCodec.from_rig(SHUFFLED)
    assert codec.holding_runs == [(0, 2), (5, 2)] and codec.input_runs == [(0, 8), (20, 2)]
    core = codec.without_extras()
    assert core.registers.extra_inputs == () and core.input_runs == [(0, 8)] and core.extra_runs == []
    assert (core.signal, core.plc) == (codec.signal, codec.plc) and codec.registers.extra_inputs == ("volume_m3",)


# -- values -----------------------------------------------------------------------------------------
def test_integer_types_saturate_at_exactly_their_limits():
    top, bottom = 2**31 - 1, -(2**31)
    for order in ("big", "little"):
        for value, n in ((1e12, top), (-1e12, bottom), (top, top), (bottom, bottom), (-100.0, -100), (0.4, 0)):
            words = encode_value(value, "int32", order)
            hi_lo = words if order == "big" else words[::-1]
            assert struct.unpack(">i", struct.pack(">HH", *hi_lo))[0] == n, (value, order)
            assert decode_value(words, "int32", order) == n
    assert [encode_value(v, "int16", "big")[0] for v in (40000, -40000, -1, 32767, -32768)] == [
        0x7FFF, 0x8000, 0xFFFF, 0x7FFF, 0x8000]
    assert [decode_value([w], "int16", "big") for w in (0x7FFF, 0x8000, 0xFFFF)] == [32767, -32768, -1]
    assert [encode_value(v, "uint16", "big") for v in (-5, 0, 1, 65535, 65536, 1e9)] == [
        [0], [0], [1], [65535], [65535], [65535]]
    assert decode_value([65535, 7], "uint16", "big") == 65535.0
    for kind in ("int32", "int16", "uint16"):  # no number: zero, not a crash or garbage
        assert all(decode_value(encode_value(x, kind, "big"), kind, "big") == 0 for x in (math.nan, math.inf))


def test_scales_divide_on_the_way_back_and_default_to_one():
    assert encode_value(3.0, "int16", "big") == [3] and decode_value([3], "int16", "big") == 3.0
    assert encode_value(12.34, "int32", "big", 100.0) == [0, 1234]
    assert decode_value([0, 1234], "int32", "big", 100.0) == pytest.approx(12.34)
    assert decode_value([0xFFFF, 0xFFFF], "int32", "big", 4.0) == -0.25  # signed, then scaled
    assert decode_value([0x1234], "int16", "little", 2.0) == 0x1234 / 2.0
    for fn, args in ((encode_value, (1.0,)), (decode_value, ([0, 0],))):
        with pytest.raises(ValueError, match=r"^unknown register type 'int8'$"):
            fn(*args, "int8", "big")


def test_force_scale_applies_to_the_forces_alone_and_zero_means_the_feedback_scale():
    r = SHUFFLED.registers
    assert [r.scale_of(n) for n in ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N")] == [
        10.0, 10.0, 0.5, 0.5]
    plain = parse_rig('[registers]\nfeedback_type = "int32"\nfeedback_scale = 3.0\n', "plain.toml").registers
    assert plain.scale_of("hoist_force_N") == 3.0 and plain.scale_of("crowd_speed_rpm") == 3.0


def test_feedback_in_a_shuffled_little_endian_int16_map():
    codec = RegisterCodec.from_rig(SHUFFLED)
    fb = Feedback(hoist_speed_rpm=-12.3, crowd_speed_rpm=45.6, hoist_force_N=-2000.0, crowd_force_N=9000.0,
                  status_word=0x21, fault_code=3, heartbeat_echo=0x1FFFF, cycle_counter=9, extra={})
    image = codec.encode_feedback(fb)
    assert image == {0: 0x21, 1: 3, 2: 0xFFFF, 3: 9, 4: 456, 5: (-123) & 0xFFFF, 6: (-1000) & 0xFFFF, 7: 4500,
                     20: 0, 21: 0}  # an extra the plant did not give is 0.0 (float32 0 = two zero words)
    back = codec.decode_feedback(image)
    assert (back.hoist_speed_rpm, back.crowd_speed_rpm, back.hoist_force_N, back.crowd_force_N) == (
        -12.3, 45.6, -2000.0, 9000.0)
    assert back.extra == {"volume_m3": 0.0} and back.heartbeat_echo == 0xFFFF
    del image[7]  # the last register of the block missing: named
    with pytest.raises(RegisterDecodeError, match="input register 7 missing"):
        codec.decode_feedback(image)


@pytest.mark.parametrize("kind", ["float32", "int32"])
def test_two_register_values_and_extras_follow_the_word_order(kind):
    rig = parse_rig(f'[registers]\nword_order = "little"\nfeedback_type = "{kind}"\nfeedback_scale = 1000.0\n'
                    'force_scale = 1.0\n', "little.toml")
    codec, r = RegisterCodec.from_rig(rig), rig.registers
    fb = Feedback(1.5, -2.25, 70000.0, -3.0, 1, 0, 2, 3, extra={"volume_m3": 1.5, "teeth_y_m": -0.75})
    image = codec.encode_feedback(fb)
    if kind == "float32":
        assert [image[r.hoist_speed_rpm], image[r.hoist_speed_rpm + 1]] == [0x0000, 0x3FC0]  # 1.5f, low word first
    else:
        assert [image[r.hoist_speed_rpm], image[r.hoist_speed_rpm + 1]] == [1500, 0]
        assert [image[r.hoist_force_N], image[r.hoist_force_N + 1]] == [70000 & 0xFFFF, 70000 >> 16]
    start = r.extra_inputs_start + 2 * r.extra_inputs.index("volume_m3")
    assert [image[start], image[start + 1]] == [0x0000, 0x3FC0]  # extras are float32 in the same order
    back = codec.decode_feedback(image)
    assert (back.hoist_speed_rpm, back.crowd_speed_rpm, back.hoist_force_N, back.crowd_force_N) == (
        1.5, -2.25, 70000.0, -3.0)
    assert back.extra["volume_m3"] == 1.5 and back.extra["teeth_y_m"] == -0.75


# -- setpoints ----------------------------------------------------------------------------------------
def test_setpoint_and_control_word_limits_name_what_is_refused():
    codec = RegisterCodec.from_rig(RIG)
    codec.check_setpoints(Setpoints(24.0, 0.0, 0xFFFF))  # the limits themselves pass
    with pytest.raises(SetpointOutOfRange, match=r"^crowd setpoint 24\.001 mA is outside 0\.\.24\.0 mA "
                                                 r"\(plc\.setpoint_max_mA\); not sent$"):
        codec.check_setpoints(Setpoints(1.0, 24.001, 0))
    with pytest.raises(SetpointOutOfRange, match=r"^control word 65536 does not fit 16 bits$"):
        codec.check_setpoints(Setpoints(1.0, 1.0, 0x10000))
    with pytest.raises(SetpointOutOfRange, match=r"^control word -1 does not fit"):
        codec.check_setpoints(Setpoints(1.0, 1.0, -1))
    assert codec.setpoint_register_max() == 24000
    low = RegisterCodec.from_rig(parse_rig("[plc]\nsetpoint_max_mA = 20.0004\n", "low.toml"))
    assert low.setpoint_register_max() == 20000  # rounded to the µA


def test_counts_setpoints_decode_through_the_signal_scaling():
    rig = parse_rig('[registers]\nsetpoint_unit = "counts"\n', "counts.toml")
    codec, full = RegisterCodec.from_rig(rig), rig.signal.counts_full_scale
    assert codec.setpoint_register_max() == full
    assert codec.register_to_setpoint_mA(full) == pytest.approx(20.0)
    assert codec.register_to_setpoint_mA(full // 2) == pytest.approx(10.0, abs=1e-3)
    assert codec.register_to_setpoint_mA(0) == 0.0
    image = codec.encode_setpoints(Setpoints(10.0, 20.0, 3), 7)
    assert codec.decode_setpoints(image)[0].crowd_setpoint_mA == pytest.approx(20.0)
    assert RegisterCodec.from_rig(RIG).register_to_setpoint_mA(12345) == 12.345  # µA


def test_image_blocks_fill_gaps_with_zero_and_read_back_at_their_addresses():
    runs = [(5, 3), (20, 2)]
    assert RegisterCodec.image_to_blocks({5: 1, 7: 3, 21: 9, 99: 4}, runs) == [(5, [1, 0, 3]), (20, [0, 9])]
    assert RegisterCodec.blocks_to_image([(5, [1, 0, 3]), (20, [0, 9])]) == {5: 1, 6: 0, 7: 3, 20: 0, 21: 9}
