"""`hil link canopen-check`: read-only checks of a CAN interface and its two CiA 402 drives."""

from __future__ import annotations

import time

import pytest

from hil.cli import main
from hil.rig import load_rig
from plc_interface.canopen_check import check_canopen
from plc_interface.cia402_drive import EmulatedDrives
from plc_interface.link import LinkError

RIG = load_rig()


def test_the_emulated_drives_pass_every_check_and_nothing_is_written():
    channel = f"check-{time.monotonic_ns()}"
    with EmulatedDrives(RIG, None, channel=channel) as emu:
        before = {d: (drv.state, drv.node.sdo[0x6060].raw) for d, drv in emu.drives.items()}
        checks = check_canopen(f"canopen://virtual/{channel}", RIG, listen_s=0.3)
        after = {d: (drv.state, drv.node.sdo[0x6060].raw) for d, drv in emu.drives.items()}
    by_name = {c.name: c for c in checks}
    assert not [c for c in checks if c.status == "FAIL"], checks
    assert by_name["hoist (node 1) device type"].detail.startswith("0x00") and "CiA 402" in by_name["hoist (node 1) device type"].detail
    assert "velocity mode (vl) offered" in by_name["crowd (node 2) drive modes 0x6502"].detail
    assert before == after  # read-only: no state change, no mode written


def test_a_missing_node_and_a_missing_interface_are_named(capsys):
    channel = f"check-{time.monotonic_ns()}"
    with EmulatedDrives(RIG, None, channel=channel):
        assert main(["link", "canopen-check", f"canopen://virtual/{channel}?crowd_node=9&timeout=0.2",
                     "--listen", "0"]) == 1
    out = capsys.readouterr().out
    assert "FAIL  crowd (node 9)" in out and "is crowd_node=9 its node id" in out
    assert "ok    hoist (node 1) device type" in out
    # This machine has no CAN adapter: the check says so instead of a python-can traceback.
    assert main(["link", "canopen-check", "canopen://socketcan/hilnocan0"]) == 1
    assert "no network interface 'hilnocan0'" in capsys.readouterr().out


def test_canopen_check_refuses_other_links_and_emulation():
    with pytest.raises(LinkError, match="needs a canopen:// URL"):
        check_canopen("fmu:", RIG)
    with pytest.raises(LinkError, match="drop \\?emulate=1"):
        check_canopen("canopen://virtual/x?emulate=1", RIG)
