"""The register map: default addresses, validation at rig load, the codec and the docs table."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymodbus.client import ModbusTcpClient

from hil.rig import RigError, load_rig, parse_rig
from plc_interface.link import CTRL_ENABLE, CTRL_RUN, Feedback, Setpoints
from plc_interface.regmap import (
    RegisterCodec,
    RegisterDecodeError,
    SetpointOutOfRange,
    decode_value,
    encode_value,
)

ROOT = Path(__file__).resolve().parents[1]
RIG = load_rig()
CODEC = RegisterCodec.from_rig(RIG)


def rig_with(text: str):
    return parse_rig(text, "test.toml")


def test_default_map_is_the_documented_one():
    r = RIG.registers
    assert [r.hoist_setpoint_uA, r.crowd_setpoint_uA, r.control_word, r.heartbeat] == [0, 1, 2, 3]
    assert [r.hoist_speed_rpm, r.crowd_speed_rpm, r.hoist_force_N, r.crowd_force_N] == [0, 2, 4, 6]
    assert [r.status_word, r.fault_code, r.heartbeat_echo, r.cycle_counter] == [8, 9, 10, 11]
    assert r.word_order == "big" and r.feedback_type == "float32" and r.setpoint_unit == "uA"
    # One request each way per cycle with the default map.
    assert CODEC.holding_runs == [(0, 4)]
    assert CODEC.input_runs == [(0, 12 + 2 * len(r.extra_inputs))]


@pytest.mark.parametrize(
    "text, message",
    [
        ("[registers]\ncrowd_setpoint_uA = 0\n", "overlaps"),
        ("[registers]\ncrowd_speed_rpm = 1\n", "overlaps"),  # float32 at 0-1 and 1-2
        ("[registers]\nstatus_word = 6\n", "overlaps"),
        ("[registers]\ncrowd_force_N = 65535\n", "runs past 65535"),
        ("[registers]\nheartbeat = 70000\n", "registers.heartbeat"),
        ("[registers]\nheartbeat = -1\n", "registers.heartbeat"),
        ("[registers]\nextra_inputs_start = 10\n", "overlaps"),
        ('[registers]\nextra_inputs = ["teeth_x_m"]\n', "unknown"),
        ('[registers]\nword_order = "middle"\n', "registers.word_order"),
        ('[registers]\nfeedback_type = "float64"\n', "registers.feedback_type"),
    ],
)
def test_bad_register_maps_are_rejected_when_the_rig_loads(text, message):
    with pytest.raises(RigError, match=message) as info:
        rig_with(text)
    assert "test.toml" in str(info.value)


def test_int16_feedback_frees_the_second_register():
    rig = rig_with('[registers]\nfeedback_type = "int16"\ncrowd_speed_rpm = 1\nhoist_force_N = 2\ncrowd_force_N = 3\n')
    assert [w for _n, _a, w in rig.registers.input_layout()][:4] == [1, 1, 1, 1]


def test_float32_word_order_matches_the_modbus_convention_and_pymodbus():
    # 1234.5 = 0x449A5000: big word order puts 0x449A at the lower address.
    assert encode_value(1234.5, "float32", "big") == [0x449A, 0x5000]
    assert encode_value(1234.5, "float32", "little") == [0x5000, 0x449A]
    for order in ("big", "little"):
        for x in (0.0, -12.25, 38760.0, 1e-7, -3.4e38):
            theirs = ModbusTcpClient.convert_to_registers(x, ModbusTcpClient.DATATYPE.FLOAT32, word_order=order)
            assert encode_value(x, "float32", order) == theirs
            assert decode_value(theirs, "float32", order) == struct.unpack(">f", struct.pack(">f", x))[0]


def test_integer_feedback_types_scale_and_saturate():
    assert encode_value(-12.34, "int16", "big", 10.0) == [(-123) & 0xFFFF]
    assert decode_value([(-123) & 0xFFFF], "int16", "big", 10.0) == pytest.approx(-12.3)
    assert encode_value(1e9, "int16", "big", 1.0) == [0x7FFF]
    regs = encode_value(70000.4, "int32", "little", 1.0)
    assert regs == [70000 & 0xFFFF, 70000 >> 16]
    assert decode_value(regs, "int32", "little") == 70000
    assert encode_value(float("nan"), "int32", "big") == [0, 0]


def test_feedback_round_trips_through_the_input_registers():
    fb = Feedback(812.5, -3.25, 21000.0, 9000.5, 0x0003, 0, 4242, 65535,
                  extra={"teeth_y_m": 2.75, "teeth_z_m": 0.5, "volume_m3": 0.125, "fill_factor": 0.875,
                        "hoist_energy_J": 1536.0, "crowd_energy_J": -24.5})
    back = CODEC.decode_feedback(CODEC.encode_feedback(fb))
    assert back == fb  # all values exactly representable in float32


def test_setpoints_round_trip_in_microamps_and_counts():
    sp = Setpoints(12.345, 4.0, CTRL_ENABLE | CTRL_RUN)
    image = CODEC.encode_setpoints(sp, 77)
    assert image == {0: 12345, 1: 4000, 2: 3, 3: 77}
    assert CODEC.decode_setpoints(image) == (Setpoints(12.345, 4.0, 3), 77)
    counts = RegisterCodec.from_rig(rig_with('[registers]\nsetpoint_unit = "counts"\n'))
    image = counts.encode_setpoints(Setpoints(10.0, 20.0, 0), 1)
    assert image[0] == 27648 // 2 and image[1] == 27648  # S7 convention: 20 mA = 27648


def test_a_short_answer_names_the_missing_register_both_ways():
    image = CODEC.encode_setpoints(Setpoints(5.0, 6.0, 0), 1)
    del image[3]
    with pytest.raises(RegisterDecodeError, match="holding register 3 missing"):
        CODEC.decode_setpoints(image)
    image = CODEC.encode_feedback(Feedback(1.0, 2.0, 3.0, 4.0, 0, 0, 0, 0))
    del image[9]
    with pytest.raises(RegisterDecodeError, match="input register 9 missing"):
        CODEC.decode_feedback(image)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.001, 24.001, 100.0])
def test_setpoints_out_of_range_are_refused_before_sending(bad):
    with pytest.raises(SetpointOutOfRange, match="hoist setpoint"):
        CODEC.encode_setpoints(Setpoints(bad, 0.0), 0)
    with pytest.raises(SetpointOutOfRange, match="crowd setpoint"):
        CODEC.encode_setpoints(Setpoints(0.0, bad), 0)


@given(st.floats(0.0, 24.0), st.floats(0.0, 24.0), st.integers(0, 0xFFFF), st.integers(0, 0x7FFFF))
def test_any_valid_setpoint_fits_the_registers_and_reads_back_within_half_a_microamp(h, c, cw, hb):
    image = CODEC.encode_setpoints(Setpoints(h, c, cw), hb)
    assert all(0 <= v <= 0xFFFF for v in image.values())
    sp, hb_back = CODEC.decode_setpoints(image)
    # Half a microamp is the quantisation (a tie such as 0.0625 mA rounds to even: 62 uA); the
    # 1e-12 is the float error of the mA difference itself, not slack in the scaling.
    half_uA = 0.0005 + 1e-12
    assert abs(sp.hoist_setpoint_mA - h) <= half_uA and abs(sp.crowd_setpoint_mA - c) <= half_uA
    assert sp.control_word == cw and hb_back == hb & 0xFFFF


@given(st.floats(allow_nan=False, allow_infinity=False, width=32), st.sampled_from(["big", "little"]))
def test_any_float32_survives_both_word_orders(x, order):
    assert decode_value(encode_value(x, "float32", order), "float32", order) == x


def test_docs_table_agrees_with_the_default_map():
    doc = (ROOT / "docs" / "registers.md").read_text()
    rows = re.findall(r"^\|\s*(holding|input)\s*\|\s*(\d+)(?:[–-](\d+))?\s*\|\s*`(\w+)`", doc, re.M)
    documented = {(kind, name): int(a) for kind, a, _b, name in rows}
    r = RIG.registers
    expected = {("holding", n): a for n, a, _w in r.holding_layout()}
    expected |= {("input", n): a for n, a, _w in r.input_layout()}
    assert documented == expected
