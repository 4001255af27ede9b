"""Properties of the link's controlword walk against the CiA 402 transitions (no bus): from any
state, the bench's control word brings a drive where it asks, in at most three commands, and
setpoints map to targets inside the drive's limits."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.rig import load_rig
from planner.signal import mA_to_rpm
from plc_interface import cia402
from plc_interface.canopen_link import CanopenLink
from plc_interface.cia402 import State
from plc_interface.link import CTRL_ENABLE, CTRL_FAULT_RESET, CTRL_RUN, CTRL_STOP

RIG = load_rig()
LIVE = [State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
        State.QUICK_STOP_ACTIVE]


def walk(state: State, control_word: int, previous_cw: int, steps: int = 4) -> list[State]:
    """Apply the link's command and the drive's transition `steps` times; a quick stop ends
    (switch on disabled) at the next step, as it does once the motor stands."""
    link = CanopenLink(RIG, interface="virtual", channel="walk")
    link.states["hoist"] = state
    link.sent_controlword["hoist"] = previous_cw
    seen = []
    for _ in range(steps):
        cw = link._controlword("hoist", control_word)
        if link.states["hoist"] is State.QUICK_STOP_ACTIVE:
            link.states["hoist"] = State.SWITCH_ON_DISABLED  # quick stop option 2: done at standstill
        new = cia402.next_state(link.states["hoist"], cw, link.sent_controlword["hoist"])
        link.sent_controlword["hoist"] = cw
        link.states["hoist"] = new
        seen.append(new)
    return seen


prev_cw = st.sampled_from([0x00, 0x06, 0x07, 0x0F, 0x7F, 0x02, 0x80])


@settings(max_examples=200, deadline=None)
@given(state=st.sampled_from(LIVE), prev=prev_cw)
def test_run_reaches_operation_enabled_within_three_commands_and_stays(state, prev):
    seen = walk(state, CTRL_ENABLE | CTRL_RUN, prev & 0x7F, steps=5)
    # A quick stop in progress must end first (the command sent meanwhile is spent on it).
    budget = 4 if state is State.QUICK_STOP_ACTIVE else 3
    assert State.OPERATION_ENABLED in seen[:budget]
    assert seen[-2:] == [State.OPERATION_ENABLED] * 2


@settings(max_examples=200, deadline=None)
@given(state=st.sampled_from(LIVE), prev=prev_cw)
def test_enable_alone_holds_the_drive_switched_on(state, prev):
    seen = walk(state, CTRL_ENABLE, prev & 0x7F)
    assert seen[-1] is State.SWITCHED_ON and seen[-2] is State.SWITCHED_ON


@settings(max_examples=200, deadline=None)
@given(state=st.sampled_from(LIVE), prev=prev_cw, extra=st.sampled_from([0, CTRL_ENABLE, CTRL_ENABLE | CTRL_RUN]))
def test_stop_wins_over_enable_and_ends_with_the_power_stage_off(state, prev, extra):
    seen = walk(state, CTRL_STOP | extra, prev & 0x7F)
    assert State.OPERATION_ENABLED not in seen
    assert seen[-1] is State.SWITCH_ON_DISABLED


@settings(max_examples=100, deadline=None)
@given(prev=prev_cw, run=st.booleans())
def test_fault_reset_leaves_fault_whatever_was_sent_before(prev, run):
    cw = CTRL_FAULT_RESET | (CTRL_ENABLE | CTRL_RUN if run else 0)
    seen = walk(State.FAULT, cw, prev, steps=2)
    assert State.SWITCH_ON_DISABLED in seen  # one command if bit 7 was low, two if it was high


@settings(max_examples=100, deadline=None)
@given(prev=prev_cw, cw=st.sampled_from([0, CTRL_ENABLE, CTRL_ENABLE | CTRL_RUN, CTRL_STOP]))
def test_without_a_fault_reset_a_fault_stays(prev, cw):
    assert walk(State.FAULT, cw, prev & 0x7F) == [State.FAULT] * 4


@settings(max_examples=300, deadline=None)
@given(mA=st.floats(0.0, 20.0), drive=st.sampled_from(["hoist", "crowd"]))
def test_setpoints_map_to_targets_within_full_scale(mA, drive):
    fs = getattr(RIG.signal, f"{drive}_full_scale_rpm")
    rpm = round(float(mA_to_rpm(mA, fs, RIG.signal)))
    assert 0 <= rpm <= fs <= getattr(RIG.drives, drive).rated_speed_rpm  # the emulated 0x6046:02
    assert -32768 <= rpm <= 32767  # INTEGER16 of 0x6042
    data = cia402.RPDO1.pack(cia402.CMD_ENABLE_OPERATION_VL, rpm, 0)
    assert cia402.RPDO1.unpack(data)[1] == rpm


@pytest.mark.parametrize("state", LIVE)
def test_no_control_word_means_shutdown(state):
    seen = walk(state, 0, 0)
    assert seen[-1] is State.READY_TO_SWITCH_ON
