"""The canopen:// link's URL and its errors at connect: device absent, wrong node id, not a CiA
402 drive, an SDO abort (the CANopen exception response), rig values the drives cannot take, and
a drive that falls silent. None of these reach a plant step, so no plant is involved."""

from __future__ import annotations

import itertools
import time

import pytest

from hil.rig import load_rig
from plc_interface.canopen_link import CanopenLink, CanopenRangeError
from plc_interface.cia402 import eds_path
from plc_interface.cia402_drive import EmulatedDrives
from plc_interface.link import LinkError, LinkTimeout, link_schemes, open_link

_n = itertools.count()


@pytest.fixture
def channel():
    return f"test-link-{time.monotonic_ns()}-{next(_n)}"


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def test_scheme_is_registered_and_url_options_parse(rig):
    assert "canopen" in link_schemes()
    link = open_link("canopen://virtual/hil0?hoist_node=5&crowd_node=0x06&master_node=100&bitrate=250000"
                     "&timeout=0.2&lockstep=0", rig, surface=None, start_yz_m=None)
    assert isinstance(link, CanopenLink)
    assert (link.interface, link.channel) == ("virtual", "hil0")
    assert link.node_ids == {"hoist": 5, "crowd": 6} and link.master_node == 100
    assert link.bitrate == 250000 and link.timeout_s == 0.2 and link.lockstep is False
    default = open_link("canopen://virtual/hil0", rig)
    assert default.node_ids == {"hoist": 1, "crowd": 2} and default.timeout_s == rig.plc.timeout_s
    assert default.lockstep is True  # a virtual bus carries emulated drives that step on SYNC
    assert open_link("canopen://socketcan/can0", rig).lockstep is False
    assert open_link("canopen://slcan//dev/ttyACM0", rig).channel == "/dev/ttyACM0"


@pytest.mark.parametrize("url,match", [
    ("canopen://virtual/hil0?node=1", "unknown option"),
    ("canopen://virtual/hil0?hoist_node=0", "not a CANopen node id"),
    ("canopen://virtual/hil0?crowd_node=128", "not a CANopen node id"),
    ("canopen://virtual/hil0?hoist_node=2", "three different node ids"),
    ("canopen://virtual/hil0?hoist_node=one", "hoist_node='one' is not an integer"),
    ("canopen://virtual/hil0?timeout=-1", r"timeout=-1 is outside 0\.001\.\.60 s"),
    ("canopen://virtual/hil0?timeout=inf", "timeout=inf is outside"),
    ("canopen://virtual/hil0?bitrate=0", r"bitrate=0 is outside 10000\.\.1e\+06 bit/s"),
    ("canopen://virtual/hil0?lockstep=maybe", "yes/no"),
    ("canopen://virtual", "interface and a channel"),
])
def test_bad_urls_are_refused_with_the_reason(rig, url, match):
    with pytest.raises(LinkError, match=match):
        open_link(url, rig)


def test_device_absent_at_connect_times_out_naming_the_node(rig, channel):
    link = open_link(f"canopen://virtual/{channel}?timeout=0.05", rig)
    t0 = time.monotonic()
    with pytest.raises(LinkTimeout, match=r"node 1 \(hoist\) on virtual/.* did not answer"):
        link.open()
    assert time.monotonic() - t0 < 2.0
    assert link.network is None  # nothing left open


def test_wrong_node_id_is_reported_as_that_node_not_answering(rig, channel):
    with EmulatedDrives(rig, None, channel=channel):
        link = open_link(f"canopen://virtual/{channel}?crowd_node=9&timeout=0.05", rig)
        with pytest.raises(LinkTimeout, match=r"node 9 \(crowd\).*crowd_node=9"):
            link.open()


def _eds_variant(tmp_path, old: str, new: str):
    text = open(eds_path()).read()
    assert old in text
    path = tmp_path / "variant.eds"
    path.write_text(text.replace(old, new))
    return str(path)


def test_a_device_that_is_not_cia_402_is_refused(rig, channel, tmp_path):
    eds = _eds_variant(tmp_path, "DefaultValue=0x00010192", "DefaultValue=0x00000191")  # a CiA 401 I/O module
    with EmulatedDrives(rig, None, channel=channel, eds=eds):
        link = open_link(f"canopen://virtual/{channel}", rig)
        with pytest.raises(LinkError, match=r"not a CiA 402 drive \(device type 0x00000191"):
            link.open()


def test_an_sdo_abort_names_the_object_and_the_abort_code(rig, channel, tmp_path):
    # A drive without a heartbeat consumer object answers the link's write with an SDO abort.
    eds = _eds_variant(tmp_path, "[1016", "[1F16")
    with EmulatedDrives(rig, None, channel=channel, eds=eds):
        link = open_link(f"canopen://virtual/{channel}", rig)
        with pytest.raises(LinkError, match=r"refused 0x1016:1 .*Object does not exist"):
            link.open()


def test_the_drive_rejects_a_mode_other_than_velocity(rig, channel):
    import canopen

    with EmulatedDrives(rig, None, channel=channel):
        net = canopen.Network()
        net.NOTIFIER_CYCLE = 0.05  # a quick close
        net.connect(interface="virtual", channel=channel, ignore_config=True)
        try:
            node = net.add_node(1, eds_path())
            node.sdo.RESPONSE_TIMEOUT = 0.5
            with pytest.raises(canopen.SdoAbortedError) as info:
                node.sdo[0x6060].raw = 3  # profile velocity: not offered by this drive
            assert info.value.code == 0x06090030
            node.sdo[0x6060].raw = 2
            assert node.sdo[0x6061].raw == 2
            assert node.sdo[0x6076].raw == round(rig.drives.hoist.rated_torque_Nm * 1000)
        finally:
            net.disconnect()


def test_a_full_scale_above_the_drives_velocity_limit_is_refused_at_connect(rig, channel, tmp_path):
    fast = tmp_path / "fast.toml"
    fast.write_text("[signal]\nhoist_full_scale_rpm = 2000.0\n")
    with EmulatedDrives(rig, None, channel=channel):
        link = open_link(f"canopen://virtual/{channel}", load_rig(fast))
        with pytest.raises(CanopenRangeError, match=r"hoist_full_scale_rpm = 2000 rpm exceeds .*0x6046:02 = 1460"):
            link.open()


def test_drives_falling_silent_give_a_timeout_naming_each_node(rig, channel):
    emu = EmulatedDrives(rig, None, channel=channel)
    emu.start()
    link = open_link(f"canopen://virtual/{channel}?timeout=0.1", rig)
    link.open()
    try:
        emu.stop()  # both drives leave the bus (power loss, cable pulled)
        with pytest.raises(LinkTimeout, match=r"TPDO1 of CANopen node 1 \(hoist\).*node 2 \(crowd\).*0.1 s of SYNC"):
            link.read()
    finally:
        link.close()
    assert link.network is None
