"""The emulated PLC's write-path range check as a function (plc_interface/write_check.py): what
the server's access hook is told to refuse, for any function code, start address and values.

Transport-free and fast, so the mutation tests run it per mutant in `make test`;
tests/test_plc_write_check.py shows the same answers over a real Modbus TCP connection.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from hil.rig import load_rig, parse_rig
from plc_interface.regmap import RegisterCodec
from plc_interface.write_check import refusal

RIGS = {
    "uA": (load_rig(), 24000),  # plc.setpoint_max_mA = 24 mA in µA
    "uA-low": (parse_rig("[plc]\nsetpoint_max_mA = 20.5\n", "low.toml"), 20500),
    "counts": (parse_rig('[registers]\nsetpoint_unit = "counts"\n', "counts.toml"), None),  # counts full scale
    "s7": (load_rig("preset:s7-mb-server"), None),  # counts, feedback in the holding registers
}
WRITES = (6, 16, 22, 23)
READS = (3, 4)
BITS = (1, 2, 5, 15)


def limit_of(rig, limit):
    return rig.signal.counts_full_scale if limit is None else limit


def expected(rig, limit, fc, start, values):
    """The documented rule, written out independently: exception 3 if any value lands on the
    hoist or crowd setpoint register above the limit; nothing else is refused on a write."""
    r = rig.registers
    setpoints = {r.hoist_setpoint_uA, r.crowd_setpoint_uA}
    if any(start + i in setpoints and v > limit for i, v in enumerate(values)):
        return 3
    return None


def word(limit):
    return st.one_of(st.sampled_from([0, 1, limit - 1, limit, limit + 1, 0x8000, 0xFFFF]), st.integers(0, 0xFFFF))


@settings(max_examples=200, deadline=None)
@given(which=st.sampled_from(sorted(RIGS)), fc=st.sampled_from(WRITES), data=st.data())
def test_every_write_code_refuses_a_setpoint_above_the_limit_and_nothing_else(which, fc, data):
    rig, lim = RIGS[which]
    limit = limit_of(rig, lim)
    start = data.draw(st.integers(0, 6))  # the holding block (0-3 in every map here) and past it
    n = 1 if fc in (6, 22) else data.draw(st.integers(1, 4))
    values = data.draw(st.lists(word(limit), min_size=n, max_size=n))
    assert refusal(RegisterCodec.from_rig(rig), fc, start, values) == expected(rig, limit, fc, start, values)


def test_the_boundary_is_the_limit_itself_on_both_setpoints():
    for rig, lim in RIGS.values():
        codec, limit = RegisterCodec.from_rig(rig), limit_of(rig, lim)
        r = rig.registers
        for addr in (r.hoist_setpoint_uA, r.crowd_setpoint_uA):
            for fc in WRITES:
                assert refusal(codec, fc, addr, [limit]) is None
                assert refusal(codec, fc, addr, [limit + 1]) == 3
        for addr in (r.control_word, r.heartbeat):  # any 16-bit word
            assert refusal(codec, 6, addr, [0xFFFF]) is None


def test_reads_pass_and_bits_are_not_in_the_map():
    codec = RegisterCodec.from_rig(load_rig())
    for fc in READS:
        assert refusal(codec, fc, 0, []) is None
        assert refusal(codec, fc, 0, None) is None
    for fc in BITS:
        assert refusal(codec, fc, 0, [1]) == 2
        assert refusal(codec, fc, 0, []) == 2
    # A write code with nothing to store (pymodbus asks the hook before a read part) passes.
    assert refusal(codec, 23, 0, []) is None


def test_with_feedback_in_holding_registers_fc4_is_refused_and_fc3_serves_it():
    codec = RegisterCodec.from_rig(load_rig("preset:s7-mb-server"))
    assert refusal(codec, 4, 0, []) == 2
    assert refusal(codec, 3, 4, []) is None


def test_a_refused_write_is_logged_with_register_code_and_limit(caplog):
    codec = RegisterCodec.from_rig(load_rig())
    with caplog.at_level("WARNING", logger="plc_interface.write_check"):
        assert refusal(codec, 16, 0, [100, 24001, 5, 6]) == 3
    assert [r.getMessage() for r in caplog.records] == ["refused setpoint write 24001 at register 1 (FC16, max 24000)"]
