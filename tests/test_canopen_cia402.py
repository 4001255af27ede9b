"""The CiA 402 profile as both ends of the bus use it: states, statusword, controlword
transitions, vl bits, and the PDO layout the project's EDS declares."""

from __future__ import annotations

import canopen
import pytest

from plc_interface import cia402
from plc_interface.cia402 import State
from plc_interface.cia402_drive import eds_path

S = State
SHUTDOWN, SWITCH_ON, ENABLE, QSTOP, DISABLE_V = (
    cia402.CMD_SHUTDOWN, cia402.CMD_SWITCH_ON, cia402.CMD_ENABLE_OPERATION, cia402.CMD_QUICK_STOP,
    cia402.CMD_DISABLE_VOLTAGE)


@pytest.mark.parametrize("state", list(State))
def test_statusword_decodes_back_to_its_state(state):
    for kw in ({}, {"target_reached": True}, {"internal_limit": True}, {"remote": False}):
        sw = cia402.statusword(state, **kw)
        assert cia402.state_of(sw) is state
    # Manufacturer bits and warning do not change the state.
    assert cia402.state_of(cia402.statusword(state) | 0xC080) is state


def test_statusword_patterns_are_the_standard_ones():
    # CiA 402-2 statusword table, with bit 4 (voltage enabled) and bit 9 (remote) as a drive sets them.
    assert cia402.statusword(S.SWITCH_ON_DISABLED, remote=False) & 0x6F == 0x60
    assert cia402.statusword(S.READY_TO_SWITCH_ON, remote=False) == 0x31
    assert cia402.statusword(S.SWITCHED_ON, remote=False) == 0x33
    assert cia402.statusword(S.OPERATION_ENABLED, remote=False) == 0x37
    assert cia402.statusword(S.QUICK_STOP_ACTIVE, remote=False) == 0x17
    assert cia402.statusword(S.FAULT, remote=False) & 0x4F == 0x08
    with pytest.raises(ValueError, match="no CiA 402 state"):
        cia402.state_of(0x000C)  # fault with operation enabled: no such state


TRANSITIONS = [
    # (from, controlword, to, CiA 402 transition)
    (S.SWITCH_ON_DISABLED, SHUTDOWN, S.READY_TO_SWITCH_ON),  # 2
    (S.SWITCH_ON_DISABLED, SWITCH_ON, S.SWITCH_ON_DISABLED),  # not a transition from here
    (S.SWITCH_ON_DISABLED, ENABLE, S.SWITCH_ON_DISABLED),
    (S.READY_TO_SWITCH_ON, SWITCH_ON, S.SWITCHED_ON),  # 3
    (S.READY_TO_SWITCH_ON, DISABLE_V, S.SWITCH_ON_DISABLED),  # 7
    (S.READY_TO_SWITCH_ON, QSTOP, S.SWITCH_ON_DISABLED),  # 7
    (S.SWITCHED_ON, ENABLE, S.OPERATION_ENABLED),  # 4
    (S.SWITCHED_ON, SHUTDOWN, S.READY_TO_SWITCH_ON),  # 6
    (S.SWITCHED_ON, DISABLE_V, S.SWITCH_ON_DISABLED),  # 10
    (S.SWITCHED_ON, QSTOP, S.SWITCH_ON_DISABLED),  # 10
    (S.OPERATION_ENABLED, cia402.CMD_DISABLE_OPERATION, S.SWITCHED_ON),  # 5
    (S.OPERATION_ENABLED, SHUTDOWN, S.READY_TO_SWITCH_ON),  # 8
    (S.OPERATION_ENABLED, DISABLE_V, S.SWITCH_ON_DISABLED),  # 9
    (S.OPERATION_ENABLED, QSTOP, S.QUICK_STOP_ACTIVE),  # 11
    (S.OPERATION_ENABLED, cia402.CMD_ENABLE_OPERATION_VL, S.OPERATION_ENABLED),
    (S.QUICK_STOP_ACTIVE, DISABLE_V, S.SWITCH_ON_DISABLED),  # 12
    (S.QUICK_STOP_ACTIVE, ENABLE, S.QUICK_STOP_ACTIVE),  # 16 only for option codes 5-8
    (S.FAULT, SHUTDOWN, S.FAULT),
    (S.FAULT, cia402.CMD_FAULT_RESET, S.SWITCH_ON_DISABLED),  # 15
]


@pytest.mark.parametrize("start,cw,end", TRANSITIONS)
def test_device_control_transitions(start, cw, end):
    assert cia402.next_state(start, cw, previous_controlword=0) is end


def test_fault_reset_acts_on_the_rising_edge_only():
    assert cia402.next_state(S.FAULT, 0x80, previous_controlword=0x80) is S.FAULT
    assert cia402.next_state(S.FAULT, 0x80, previous_controlword=0x00) is S.SWITCH_ON_DISABLED
    # Bit 7 outside fault does nothing (fault reset has priority over the other bits).
    assert cia402.next_state(S.SWITCHED_ON, 0x80 | ENABLE) is S.SWITCHED_ON


def test_quick_stop_option_codes():
    assert cia402.next_state(S.QUICK_STOP_ACTIVE, ENABLE, quick_stop_option=6) is S.OPERATION_ENABLED  # 16
    assert cia402.next_state(S.OPERATION_ENABLED, QSTOP, quick_stop_option=0) is S.SWITCH_ON_DISABLED
    assert cia402.is_quick_stop_finished(2) and not cia402.is_quick_stop_finished(6)


def test_the_walk_to_operation_enabled_takes_three_commands():
    state = S.SWITCH_ON_DISABLED
    for cw in (SHUTDOWN, SWITCH_ON, cia402.CMD_ENABLE_OPERATION_VL):
        state = cia402.next_state(state, cw)
    assert state is S.OPERATION_ENABLED


def test_vl_controlword_bits_select_the_ramp_input():
    run = cia402.CMD_ENABLE_OPERATION_VL
    assert cia402.vl_demand_rpm(run, 700.0, 100.0) == 700.0
    assert cia402.vl_demand_rpm(run | cia402.CW_HALT, 700.0, 100.0) == 0.0
    assert cia402.vl_demand_rpm(run & ~cia402.CW_VL_RFG_ENABLE, 700.0, 100.0) == 0.0
    assert cia402.vl_demand_rpm(run & ~cia402.CW_VL_RFG_UNLOCK, 700.0, 100.0) == 100.0  # frozen
    assert cia402.vl_demand_rpm(run & ~cia402.CW_VL_RFG_USE_REF, 700.0, 100.0) == 0.0
    # A master that sends plain 0x0F (no vl ramp bits) gets a standing motor, as CiA 402 says.
    assert cia402.vl_demand_rpm(cia402.CMD_ENABLE_OPERATION, 700.0, 0.0) == 0.0


def test_pdo_layouts_fit_a_can_frame_and_round_trip():
    for layout in (cia402.RPDO1, cia402.TPDO1, cia402.TPDO2):
        assert sum(e.bits for e in layout.entries) <= 64
    data = cia402.TPDO1.pack(0x0237, -12, 1500, 0x8130)
    assert len(data) == 8
    assert cia402.TPDO1.unpack(data) == (0x0237, -12, 1500, 0x8130)
    assert cia402.RPDO1.cob_id(3) == 0x203 and cia402.TPDO2.cob_id(3) == 0x283


@pytest.mark.parametrize("node_id", [1, 2, 42])
def test_the_projects_eds_declares_the_same_pdo_mapping_and_objects(node_id):
    od = canopen.import_od(eds_path(), node_id)
    for layout, com, mapping in ((cia402.RPDO1, 0x1400, 0x1600), (cia402.TPDO1, 0x1800, 0x1A00),
                                 (cia402.TPDO2, 0x1801, 0x1A01)):
        assert od[com][1].default == layout.cob_id(node_id)
        assert od[com][2].default == cia402.TRANSMISSION_SYNC
        assert od[mapping][0].default == len(layout.entries)
        for sub, e in enumerate(layout.entries, start=1):
            assert od[mapping][sub].default == (e.index << 16) | (e.subindex << 8) | e.bits
            obj = od[e.index]
            assert obj.pdo_mappable, hex(e.index)
            assert len(obj) == e.bits
    assert od[0x1000].default & 0xFFFF == cia402.DEVICE_TYPE_PROFILE
    assert od[0x6502].default & cia402.SUPPORTED_MODE_VL_BIT
    assert od[0x6042].data_type == canopen.objectdictionary.INTEGER16  # vl target velocity, rpm
    assert od[0x6044].data_type == canopen.objectdictionary.INTEGER16  # vl velocity actual, rpm


def test_the_eds_object_lists_match_its_object_sections():
    import configparser
    import re

    eds = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    eds.optionxform = str
    eds.read(eds_path())
    listed = set()
    for section in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        n = int(eds.get(section, "SupportedObjects"))
        entries = {int(eds.get(section, str(i)), 16) for i in range(1, n + 1)}
        assert len(entries) == n, section
        listed |= entries
    defined = {int(s, 16) for s in eds.sections() if re.fullmatch(r"[0-9A-F]{4}", s)}
    assert listed == defined
    for index in defined:
        sec = f"{index:04X}"
        subs = [s for s in eds.sections() if s.startswith(sec + "sub")]
        if int(eds.get(sec, "ObjectType"), 0) in (0x8, 0x9):
            assert int(eds.get(sec, "SubNumber")) == len(subs), sec
        else:
            assert not subs, sec
    # CiA 301 mandatory objects, and the manufacturer range holds only manufacturer objects.
    assert {0x1000, 0x1001, 0x1018} <= defined
    assert all(0x2000 <= int(eds.get("ManufacturerObjects", str(i)), 16) < 0x6000
               for i in range(1, int(eds.get("ManufacturerObjects", "SupportedObjects")) + 1))


def test_the_eds_has_the_cia306_file_info_and_only_cia306_object_keys():
    import configparser
    import re

    eds = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    eds.optionxform = str
    eds.read(eds_path())
    info = eds["FileInfo"]
    # CiA 306: times as hh:mm(AM|PM), dates as mm-dd-yyyy.
    for key in ("CreationTime", "ModificationTime"):
        assert re.fullmatch(r"(0\d|1[0-2]):[0-5]\d(AM|PM)", info[key]), key
    for key in ("CreationDate", "ModificationDate"):
        assert re.fullmatch(r"(0[1-9]|1[0-2])-(0[1-9]|[12]\d|3[01])-\d{4}", info[key]), key
    object_keys = {"ParameterName", "ObjectType", "DataType", "AccessType", "DefaultValue", "PDOMapping",
                   "SubNumber", "LowLimit", "HighLimit", "ObjFlags", "CompactSubObj", "Denotation"}
    for section in eds.sections():
        if re.fullmatch(r"[0-9A-F]{4}(sub[0-9A-F]+)?", section):
            extra = set(eds[section]) - object_keys
            assert not extra, f"[{section}]: {extra} is not a CiA 306 object key"
