"""Every shipped PLC preset against an independent server laid out that way (libmodbus, C:
tests/data/core_plc.c), and `hil rig presets` / `--rig preset:NAME`."""

from __future__ import annotations

import json
import time

import pytest

from hil.cli import main
from hil.rig import load_rig, preset_names
from plc_interface.link import CTRL_ENABLE, CTRL_RUN, LinkError, Setpoints, open_link

# preset -> how the independent PLC is laid out (its command line): each is that PLC's own map.
LAYOUTS = {
    "core": [],
    "s7-mb-server": ["table=holding", "sp=0", "fb=4", "order=big", "unit=255", "spunit=counts"],
    "codesys": ["order=little"],
    "scaled-int16": ["type=int16", "scale=10", "fscale=0.1"],
    "scaled-int32-little": ["type=int32", "order=little", "scale=100", "fscale=10", "unit=2"],
}
# The independent PLC's plant: speed -> full scale * mA / 20 (first order), F_h = 4000 + 3 n_h.
HOIST_FULL_RPM = 1460.0


def test_every_shipped_preset_has_an_interop_layout():
    assert sorted(LAYOUTS) == preset_names()


def drive(link, hoist_mA: float, seconds: float):
    """Enable, run at hoist_mA for `seconds` at about 10 ms a cycle; the last feedback."""
    fb = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.write(Setpoints(hoist_mA, 0.0, CTRL_ENABLE | CTRL_RUN))
        link.heartbeat()
        fb = link.read()
        time.sleep(0.008)
    return fb


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_preset_against_an_independent_plc_laid_out_that_way(name, core_plc):
    port = core_plc(*LAYOUTS[name])
    rig = load_rig(f"preset:{name}")
    with open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=1", rig) as link:
        first = link.read()
        assert link.notices == []  # a preset lists no extras, so there is nothing to probe
        fb = drive(link, 10.0, 0.8)  # half of 20 mA: half the full-scale speed
        hb = link._heartbeat
        setpoints, held_hb = link.read_holding()
    assert fb.status_word & 0x2, f"not running: 0x{fb.status_word:04x}"  # running
    assert fb.hoist_speed_rpm == pytest.approx(HOIST_FULL_RPM / 2, rel=0.02)  # scaling and word order
    # The force is made from the speed by the PLC: a wrong force scale or word order shows here.
    assert fb.hoist_force_N == pytest.approx(4000 + 3 * fb.hoist_speed_rpm, abs=12)
    assert hb - 3 <= fb.heartbeat_echo <= hb and fb.cycle_counter != first.cycle_counter  # a scan or two behind
    assert setpoints.hoist_setpoint_mA == pytest.approx(10.0, abs=1e-3) and held_hb in (hb - 1, hb)


@pytest.mark.parametrize("name, wrong", [("codesys", "core"), ("s7-mb-server", "core"),
                                         ("scaled-int32-little", "codesys"), ("scaled-int16", "core")])
def test_the_wrong_preset_is_caught(name, wrong, core_plc):
    """A preset that does not fit the PLC fails loudly (an exception) or reads values that are
    visibly wrong: the interop test above can fail."""
    port = core_plc(*LAYOUTS[name])
    try:
        with open_link(f"modbus-tcp://127.0.0.1:{port}?timeout=1", load_rig(f"preset:{wrong}")) as link:
            fb = drive(link, 10.0, 0.5)
    except LinkError:
        return
    assert fb.hoist_speed_rpm != pytest.approx(HOIST_FULL_RPM / 2, rel=0.02) or not fb.status_word & 0x2


def test_rig_presets_cli_lists_prints_and_checks(capsys):
    assert main(["rig", "presets"]) == 0
    out = capsys.readouterr().out
    for name in preset_names():
        assert f"preset:{name}" in out
    assert main(["rig", "presets", "s7-mb-server"]) == 0
    assert 'feedback_table = "holding"' in capsys.readouterr().out
    assert main(["rig", "presets", "nope"]) == 2
    assert "no such preset; known: codesys" in capsys.readouterr().err


def test_link_check_with_a_preset_rig(core_plc, capsys):
    port = core_plc(*LAYOUTS["s7-mb-server"])
    assert main(["link", "check", f"modbus-tcp://127.0.0.1:{port}", "--rig", "preset:s7-mb-server", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["status"] == ["ready", "stopped"] and report["hoist_force_N"] == 4000.0
    # The default rig reads input registers, which this PLC does not serve at all.
    assert main(["link", "check", f"modbus-tcp://127.0.0.1:{port}?unit=255"]) == 2
    assert "exception 2" in capsys.readouterr().err


def test_the_emulated_plc_serves_a_preset_layout_too(fmu_path):
    """`hil emulate-plc --rig preset:s7-mb-server`: feedback in the holding block, no input registers."""
    from pymodbus.client import ModbusTcpClient

    from plc_interface.emulated_plc import EmulatedPLC
    from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory

    rig = load_rig("preset:s7-mb-server")
    plc = EmulatedPLC(rig, fmu_plant_factory(rig, str(fmu_path), None, None), plant_fault_mask=fmu_fault_mask()).start()
    try:
        with open_link(plc.url, rig) as link:
            fb = drive(link, 10.0, 0.3)
        assert fb.status_word & 0x2 and fb.hoist_force_N > 100 and link.notices == []
        raw = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=1)
        assert raw.connect()
        try:
            assert raw.read_input_registers(0, count=1, device_id=255).exception_code == 2
            assert len(raw.read_holding_registers(0, count=16, device_id=255).registers) == 16
        finally:
            raw.close()
    finally:
        plc.stop()
