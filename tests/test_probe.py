"""`hil link probe` and `hil link watch`: against the emulated PLC (pymodbus) and against
independent PLCs laid out as each preset (libmodbus, tests/data/core_plc.c)."""

from __future__ import annotations

import json
import tomllib

import pytest
from test_presets import LAYOUTS

from hil.cli import main
from hil.rig import load_rig
from plc_interface.emulated_plc import EmulatedPLC
from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory
from plc_interface.link import open_link
from plc_interface.probe import ProbeError, probe

RIG = load_rig()
KEYS = ("feedback_table", "feedback_type", "hoist_setpoint_uA", "control_word", "heartbeat", "hoist_speed_rpm",
        "crowd_speed_rpm", "hoist_force_N", "crowd_force_N", "status_word", "fault_code", "heartbeat_echo",
        "cycle_counter")


@pytest.fixture(scope="module")
def emulated(fmu_path):
    plc = EmulatedPLC(RIG, fmu_plant_factory(RIG, str(fmu_path), None, None), plant_fault_mask=fmu_fault_mask()).start()
    yield plc
    plc.stop()


def test_probe_identifies_the_default_map_on_the_emulated_plc(emulated):
    result = probe(emulated.url, RIG)
    assert result.answering == {"holding": [(0, 4)], "input": [(0, 24)]}
    assert result.bits == {"coils": False, "discrete_inputs": False}
    assert result.counters["input"] == [11]  # the cycle counter
    best = result.best
    assert best.name.startswith("the rig's map")
    for key in KEYS + ("word_order",):
        assert best.registers[key] == getattr(RIG.registers, key), key
    frag = tomllib.loads(result.fragment())
    assert frag["registers"]["cycle_counter"] == 11 and frag["plc"]["unit_id"] == 1
    assert best.unmeasured == {} and "NOT MEASURED" not in result.fragment()  # float32: no scale to guess
    print(f"probe of the emulated PLC: {result.requests} requests in {result.elapsed_s:.2f} s")


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_probe_identifies_a_preset_shaped_independent_plc(name, core_plc):
    port = core_plc(*LAYOUTS[name])
    want = load_rig(f"preset:{name}")
    result = probe(f"modbus-tcp://127.0.0.1:{port}?unit={want.plc.unit_id}", RIG)
    best = result.best
    assert best is not None, [c.reasons for c in result.candidates]
    for key in KEYS:
        assert best.registers[key] == getattr(want.registers, key), (key, best.name)
    if want.registers.feedback_type != "int16":
        assert best.registers["word_order"] == want.registers.word_order, best.name
    print(f"probe of {name}: {best.name}, {result.requests} requests in {result.elapsed_s:.2f} s")


def test_probe_move_sees_the_speeds_follow_and_stops(emulated, capsys):
    assert main(["link", "probe", emulated.url, "--move", "--yes", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert 0 in report["moved"]["input"] and 2 in report["moved"]["input"]  # hoist and crowd speed
    best = next(c for c in report["candidates"] if c["name"] == report["best"])
    assert any("hoist speed followed the setpoint" in r for r in best["reasons"])
    with open_link(emulated.url, RIG) as link:  # the probe left the drives stopped
        sp, _hb = link.read_holding()
        assert sp.control_word == 8 and sp.hoist_setpoint_mA == 0.0


def test_probe_move_needs_a_confirmation_and_writes_nothing_without(emulated, capsys):
    link = open_link(emulated.url, RIG)
    link.open()  # no context manager: its exit would write a stop
    try:
        before = link.read_holding()
        assert main(["link", "probe", emulated.url, "--move"]) == 2  # stdin is not a terminal: no
        assert "not confirmed" in capsys.readouterr().out
        assert link.read_holding() == before
    finally:
        link.close()


def test_probe_writes_the_fragment_and_refuses_what_it_cannot_probe(core_plc, tmp_path, capsys):
    port = core_plc(*LAYOUTS["codesys"])
    out = tmp_path / "bench.toml"
    assert main(["link", "probe", f"modbus-tcp://127.0.0.1:{port}", "--out", str(out)]) == 0
    assert "preset:codesys" in capsys.readouterr().out
    assert load_rig(out).registers.word_order == "little"  # the fragment is a rig file that loads
    with pytest.raises(ProbeError, match="the probe speaks Modbus"):
        probe("fmu:", RIG)
    assert main(["link", "probe", "modbus-tcp://127.0.0.1:1?timeout=0.2"]) == 2
    assert "cannot connect" in capsys.readouterr().err


def test_watch_shows_live_values_and_the_achieved_rate(core_plc, capsys):
    port = core_plc()
    assert main(["link", "watch", f"modbus-tcp://127.0.0.1:{port}", "--rate", "50", "--duration", "0.6"]) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if " Hz " in line and "hoist" in line]
    assert len(lines) >= 2 and "ready,stopped" in lines[-1]
    assert "Hz achieved (50 Hz asked)" in out
    assert main(["link", "watch", f"modbus-tcp://127.0.0.1:{port}", "--rate", "0"]) == 2


def test_probe_move_infers_a_layout_no_preset_has(core_plc):
    # int32, high word first, 10 counts per rpm and per N: no preset is laid out like this.
    port = core_plc("type=int32", "order=big", "scale=10")
    result = probe(f"modbus-tcp://127.0.0.1:{port}", RIG, move=True)
    best = result.best
    assert best.name.startswith("inferred"), [(c.name, c.score) for c in result.candidates]
    r = best.registers
    assert (r["feedback_type"], r["word_order"], r["feedback_scale"]) == ("int32", "big", 10.0)
    assert (r["hoist_speed_rpm"], r["crowd_force_N"], r["status_word"], r["cycle_counter"]) == (0, 6, 8, 11)
    assert any("hoist speed followed the setpoint" in x for x in best.reasons)
    assert list(best.unmeasured) == ["force_scale"]  # the move measured feedback_scale, not the forces'
    assert "feedback_scale = 10.0\n" in result.fragment()
    with open_link(f"modbus-tcp://127.0.0.1:{port}", load_rig_text(result.fragment())) as link:
        fb = link.read()  # the fragment reads it right: this PLC's force is 4000 N + 3 N/rpm x hoist speed
        assert fb.hoist_force_N == pytest.approx(4000.0 + 3 * fb.hoist_speed_rpm, abs=0.5)


def load_rig_text(text: str):
    from hil.rig import parse_rig

    return parse_rig(text, "<probe fragment>")


def test_probe_at_rest_marks_the_integer_scales_it_cannot_measure(core_plc):
    # The same PLC as above (int32, 10 counts per rpm and per N), probed without --move: the layout
    # is found, the scale is not, and the fragment says so on the key's own line.
    port = core_plc("type=int32", "order=big", "scale=10")
    result = probe(f"modbus-tcp://127.0.0.1:{port}", RIG)
    best = result.best
    assert best.name.startswith("inferred") and best.registers["feedback_type"] == "int32"
    assert set(best.unmeasured) == {"feedback_scale", "force_scale"}
    text = result.fragment()
    line = next(x for x in text.splitlines() if x.startswith("feedback_scale = "))
    assert line.startswith("feedback_scale = 1.0  # NOT MEASURED: at rest every speed reads 0 counts")
    assert "hoist 40000 counts" in best.unmeasured["force_scale"]  # 4000 N at rest, 10 counts per N
    assert "# NOT MEASURED (check each against the PLC program before a run): feedback_scale, force_scale" in text
    assert load_rig_text(text).registers.feedback_scale == 1.0  # still a rig file that loads
    # A preset's scale is its documentation, not a measurement: said so, with the int16 bound.
    port = core_plc(*LAYOUTS["scaled-int16"])
    best = probe(f"modbus-tcp://127.0.0.1:{port}", RIG).best
    assert best.name == "preset:scaled-int16"
    note = best.unmeasured["feedback_scale"]
    assert note.startswith("10 is preset:scaled-int16's documented feedback_scale; at rest")
    fs_rpm = max(RIG.signal.hoist_full_scale_rpm, RIG.signal.crowd_full_scale_rpm)
    assert f"int16 holds {fs_rpm:g} rpm full scale only up to {32767 / fs_rpm:.3g} counts per rpm" in note
    assert best.unmeasured["force_scale"].startswith("0.1 is preset:scaled-int16's documented force_scale")
