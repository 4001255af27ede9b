"""The CiA 402 drive profile as plain data and pure functions, shared by both ends of the bus.

The CANopen link (the master, `canopen_link.py`) and the emulated drives (`cia402_drive.py`)
speak the same profile; its facts live here once: the power drive system states and their
statusword patterns, the controlword commands, the state transitions (CiA 402-2, "device
control": transitions 0-16), the velocity-mode (vl) controlword bits, and the PDO layout the rig
uses (which the link writes to each drive at connect and both ends encode with).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from importlib import resources


class State(enum.Enum):
    """Power drive system states of CiA 402."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


# Statusword bits (CiA 402 0x6041).
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # active low: 0 = a quick stop is in progress
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11

# (mask, value) of the state bits 0-3, 5, 6 for each state (CiA 402-2, statusword table).
_STATE_PATTERNS: tuple[tuple[State, int, int], ...] = (
    (State.NOT_READY_TO_SWITCH_ON, 0x4F, 0x00),
    (State.SWITCH_ON_DISABLED, 0x4F, 0x40),
    (State.READY_TO_SWITCH_ON, 0x6F, 0x21),
    (State.SWITCHED_ON, 0x6F, 0x23),
    (State.OPERATION_ENABLED, 0x6F, 0x27),
    (State.QUICK_STOP_ACTIVE, 0x6F, 0x07),
    (State.FAULT_REACTION_ACTIVE, 0x4F, 0x0F),
    (State.FAULT, 0x4F, 0x08),
)
_STATE_BITS = {state: value for state, _, value in _STATE_PATTERNS}

# Controlword (CiA 402 0x6040): the device-control commands and the vl-mode bits.
CW_SWITCH_ON = 1 << 0
CW_ENABLE_VOLTAGE = 1 << 1
CW_QUICK_STOP = 1 << 2  # active low
CW_ENABLE_OPERATION = 1 << 3
CW_VL_RFG_ENABLE = 1 << 4  # vl: 0 = ramp function generator output forced to 0
CW_VL_RFG_UNLOCK = 1 << 5  # vl: 0 = ramp output frozen at its present value
CW_VL_RFG_USE_REF = 1 << 6  # vl: 0 = ramp input (the target velocity) forced to 0
CW_FAULT_RESET = 1 << 7  # acts on the rising edge
CW_HALT = 1 << 8

CMD_SHUTDOWN = 0x0006
CMD_SWITCH_ON = 0x0007
CMD_DISABLE_VOLTAGE = 0x0000
CMD_QUICK_STOP = 0x0002
CMD_DISABLE_OPERATION = 0x0007
CMD_ENABLE_OPERATION = 0x000F
CMD_FAULT_RESET = 0x0080
VL_RAMP_BITS = CW_VL_RFG_ENABLE | CW_VL_RFG_UNLOCK | CW_VL_RFG_USE_REF
# Enable operation as a vl-mode master sends it: the three ramp bits set so the target is followed.
CMD_ENABLE_OPERATION_VL = CMD_ENABLE_OPERATION | VL_RAMP_BITS

MODE_VELOCITY = 2  # 0x6060 / 0x6061: vl (velocity mode)
DEVICE_TYPE_PROFILE = 402  # 0x1000 bits 0-15
SUPPORTED_MODE_VL_BIT = 1 << 1  # 0x6502

# Error codes (0x603F) the emulated drive raises (CiA 301 / CiA 402 emergency error codes).
ERR_NONE = 0x0000
ERR_HEARTBEAT = 0x8130  # life guard or heartbeat error
ERR_GENERIC = 0x1000
ERR_SOFTWARE = 0x6100  # internal software (the plant failed to step)
ERR_SPEED = 0x8400  # velocity / speed controller
ERR_MOTOR_BLOCKED = 0x7121
ERR_ENVELOPE = 0xFF01  # device specific: the plant's geometry fault (the dipper left its envelope)

DRIVES = ("hoist", "crowd")
EDS_NAME = "shovel_drive.eds"


def eds_path() -> str:
    """Path of the EDS the project owns (shipped as package data)."""
    return str(resources.files("plc_interface").joinpath(EDS_NAME))


def statusword(state: State, *, remote: bool = True, target_reached: bool = False,
               internal_limit: bool = False) -> int:
    """The statusword a drive in `state` reports (bits 0-6 from the state, 9-11 as given)."""
    sw = _STATE_BITS[state]
    if state not in (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, State.FAULT):
        sw |= SW_VOLTAGE_ENABLED
    if state in (State.SWITCH_ON_DISABLED, State.FAULT):
        # Bit 5 is "don't care" in these states; drives commonly report it set (no quick stop).
        sw |= SW_QUICK_STOP
    if remote:
        sw |= SW_REMOTE
    if target_reached:
        sw |= SW_TARGET_REACHED
    if internal_limit:
        sw |= SW_INTERNAL_LIMIT
    return sw


def state_of(sw: int) -> State:
    """Decode the state from a statusword (the inverse of `statusword`)."""
    for state, mask, value in _STATE_PATTERNS:
        if sw & mask == value:
            return state
    # Patterns above cover every combination of bits 0-3 and 6 that CiA 402 defines; the rest
    # (e.g. fault and operation enabled at once) can only come from a broken device.
    raise ValueError(f"statusword 0x{sw:04X} matches no CiA 402 state")


def is_quick_stop_finished(option_code: int) -> bool:
    """Quick stop option codes 1-4 end in switch on disabled once the motor stands (0x605A)."""
    return 1 <= option_code <= 4


def next_state(state: State, controlword: int, previous_controlword: int = 0,
               quick_stop_option: int = 2) -> State:
    """Device-control transition for one controlword (CiA 402-2 transitions 2-12, 15, 16).

    Automatic transitions (0, 1, 13, 14 and the end of a quick stop) are not commands and are
    made by the drive itself; `fault reset` acts only on the rising edge of bit 7.
    """
    cw = controlword
    if state is State.FAULT:
        if cw & CW_FAULT_RESET and not previous_controlword & CW_FAULT_RESET:
            return State.SWITCH_ON_DISABLED  # 15
        return state
    if state in (State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON):
        return state
    if cw & CW_FAULT_RESET:
        # Bit 7 set outside fault: CiA 402 gives the fault reset priority; nothing else happens.
        return state
    disable_voltage = not cw & CW_ENABLE_VOLTAGE
    quick_stop = cw & 0x06 == 0x02
    shutdown = cw & 0x07 == 0x06
    switch_on = cw & 0x0F == 0x07
    enable_op = cw & 0x0F == 0x0F
    if state is State.SWITCH_ON_DISABLED:
        return State.READY_TO_SWITCH_ON if shutdown else state  # 2
    if state is State.READY_TO_SWITCH_ON:
        if disable_voltage or quick_stop:
            return State.SWITCH_ON_DISABLED  # 7
        if switch_on or enable_op:
            return State.SWITCHED_ON  # 3 (enable operation goes on with 4 at the next command)
        return state
    if state is State.SWITCHED_ON:
        if disable_voltage or quick_stop:
            return State.SWITCH_ON_DISABLED  # 10
        if shutdown:
            return State.READY_TO_SWITCH_ON  # 6
        if enable_op:
            return State.OPERATION_ENABLED  # 4
        return state
    if state is State.OPERATION_ENABLED:
        if disable_voltage:
            return State.SWITCH_ON_DISABLED  # 9
        if quick_stop:
            return State.QUICK_STOP_ACTIVE if quick_stop_option else State.SWITCH_ON_DISABLED  # 11
        if shutdown:
            return State.READY_TO_SWITCH_ON  # 8
        if switch_on:
            return State.SWITCHED_ON  # 5
        return state
    if state is State.QUICK_STOP_ACTIVE:
        if disable_voltage:
            return State.SWITCH_ON_DISABLED  # 12
        if enable_op and 5 <= quick_stop_option <= 8:
            return State.OPERATION_ENABLED  # 16
        return state
    raise AssertionError(state)  # pragma: no cover - every State is handled above


def vl_demand_rpm(controlword: int, target_rpm: float, previous_demand_rpm: float) -> float:
    """Velocity-mode ramp-function-generator input as the vl controlword bits select it."""
    if controlword & CW_HALT or not controlword & CW_VL_RFG_ENABLE:
        return 0.0
    if not controlword & CW_VL_RFG_UNLOCK:
        return previous_demand_rpm
    if not controlword & CW_VL_RFG_USE_REF:
        return 0.0
    return target_rpm


@dataclass(frozen=True)
class PdoEntry:
    """One object mapped into a PDO: index, subindex, and its struct code (little endian)."""

    index: int
    subindex: int
    code: str  # struct format character: H uint16, h int16, I uint32

    @property
    def bits(self) -> int:
        return struct.calcsize(self.code) * 8


@dataclass(frozen=True)
class PdoLayout:
    """A PDO's mapping; COB-ID = base + node id (the CiA 301 predefined connection set)."""

    number: int  # 1-based PDO number
    cob_base: int
    entries: tuple[PdoEntry, ...]

    @property
    def fmt(self) -> str:
        return "<" + "".join(e.code for e in self.entries)

    def cob_id(self, node_id: int) -> int:
        return self.cob_base + node_id

    def pack(self, *values: int) -> bytes:
        return struct.pack(self.fmt, *values)

    def unpack(self, data: bytes) -> tuple[int, ...]:
        return struct.unpack(self.fmt, bytes(data))


# The rig's process data, all synchronous (transmission type 1: acted on / sent at each SYNC).
RPDO1 = PdoLayout(1, 0x200, (
    PdoEntry(0x6040, 0, "H"),  # controlword
    PdoEntry(0x6042, 0, "h"),  # vl target velocity, rpm
    PdoEntry(0x2100, 0, "H"),  # bench heartbeat counter (echoed back)
))
TPDO1 = PdoLayout(1, 0x180, (
    PdoEntry(0x6041, 0, "H"),  # statusword
    PdoEntry(0x6044, 0, "h"),  # vl velocity actual value, rpm
    PdoEntry(0x6077, 0, "h"),  # torque actual value, per mille of the motor rated torque 0x6076
    PdoEntry(0x603F, 0, "H"),  # error code
))
TPDO2 = PdoLayout(2, 0x280, (
    PdoEntry(0x2101, 0, "H"),  # bench heartbeat echo
    PdoEntry(0x2102, 0, "I"),  # SYNC cycle counter (plant steps taken)
))
# For a drive without the project's manufacturer objects 0x2100-0x2102: standard objects only.
RPDO1_BASIC = PdoLayout(1, 0x200, RPDO1.entries[:2])
MANUFACTURER_OBJECTS = (0x2100, 0x2101, 0x2102)
SYNC_COB_ID = 0x080
HEARTBEAT_COB_BASE = 0x700
NMT_STATE_OPERATIONAL = 0x05
TRANSMISSION_SYNC = 1
# How long a bus's receive thread blocks between checks for shutdown (canopen's default is 1 s,
# which makes every close take a second).
NOTIFIER_CYCLE_S = 0.05
