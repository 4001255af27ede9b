"""The PLC's scan logic, independent of the transport (Modbus server or in-process `fmu:` link).

One `scan()` is one PLC cycle: take the holding registers the bench wrote (setpoints, control
word, heartbeat), run the control/status state machine and the heartbeat watchdog, check the
analog outputs (NAMUR NE43 with 4-20 mA), hand the currents to the plant, step it once and
publish its outputs as Feedback. The same object sits behind the emulated PLC and the `fmu:`
link, so a dig behaves the same whichever of the two carries it.

State machine (docs/registers.md):
- STOPPED: stop bit set or enable bit clear, or the PLC in local mode; analog outputs at the
  range's zero, drives disabled.
- READY (enabled): enable set, run clear; drives enabled at zero speed.
- RUNNING: enable and run set, stop clear; the setpoints go to the inverters.
The READY status bit says "enabled and no fault: a run bit will be obeyed" (states READY and
RUNNING), so a bench that waits for it after enable waits for the PLC to have taken the enable.

Mode: the PLC's local/remote switch is one of its digital inputs, read from the I/O image (the
plant's output `mode_remote`; a plant without it, such as the FMU, is remote). In local the
bench's control word is not obeyed (an operator has the machine): STOPPED, watchdog asleep,
status bit REMOTE clear. Back in remote, run is obeyed only after the bench has cleared it once,
so a run bit left standing does not start the machine by itself.
- FAULT (latched): watchdog, wire break/short of an analog output, a stalled drive (at its torque
  limit and not turning for plc.stall_s), or a plant error. Outputs at
  zero, drives disabled, until a rising edge of the fault-reset bit (and the cause gone).

The watchdog is armed while the bench asks for enable; a heartbeat that does not change for
longer than plc.watchdog_s trips it. Arming restarts its timer, so a bench that enables after a
long idle does not trip at once.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from planner import signal as sig
from plc_interface.link import (
    Control,
    Feedback,
    Setpoints,
    Status,
)

if TYPE_CHECKING:
    from hil.rig import Rig

log = logging.getLogger(__name__)


class FaultCode(enum.IntEnum):
    """Fault codes in the fault-code input register (docs/registers.md)."""

    NONE = 0
    WATCHDOG = 1  # heartbeat unchanged for longer than plc.watchdog_s
    HOIST_WIRE_BREAK = 2  # NE43: hoist analog output below the fault band (4-20 mA only)
    CROWD_WIRE_BREAK = 3
    HOIST_SHORT = 4  # NE43: hoist analog output above the fault band
    CROWD_SHORT = 5
    PLANT = 6  # the plant failed to step, or reported a fault bit (plant_fault_mask)
    HOIST_STALL = 7  # hoist at its torque limit below plc.stall_speed_rpm for longer than plc.stall_s
    CROWD_STALL = 8


NO_SWITCH = 1.0  # the mode switch of a plant whose I/O image has none (the FMU): remote
WIRE_FAULTS = {FaultCode.HOIST_WIRE_BREAK, FaultCode.CROWD_WIRE_BREAK, FaultCode.HOIST_SHORT, FaultCode.CROWD_SHORT}


class Plant(Protocol):
    """What the PLC drives: the FMU plant wrapper (fmu.plant.ShovelPlant) or a real I/O image."""

    def set_inputs(self, hoist_setpoint_mA: float, crowd_setpoint_mA: float, enable: bool = True) -> None: ...

    def step(self) -> Mapping[str, float]: ...


class PlcState(enum.Enum):
    STOPPED = "stopped"
    READY = "ready"
    RUNNING = "running"
    FAULT = "fault"


@dataclass(frozen=True)
class ScanResult:
    """One scan's outcome: what went to the inverters and what the bench will read."""

    state: PlcState
    hoist_output_mA: float
    crowd_output_mA: float
    feedback: Feedback


class PlcLogic:
    """The scan logic of the PLC around one plant. Call `scan()` once per PLC cycle."""

    def __init__(self, rig: Rig, plant: Plant, *, plant_fault_mask: int = 0):
        """plant_fault_mask: bits of the plant's `status_word` output that are a PLANT fault
        (for the FMU: its geometry fault, the motion left the modelled envelope)."""
        self.plant = plant
        self.plant_fault_mask = int(plant_fault_mask)
        self.signal = rig.signal
        self.watchdog_s = rig.plc.watchdog_s
        self.stall_s = rig.plc.stall_s
        self.stall_speed_rpm = rig.plc.stall_speed_rpm
        self.cycle_counter = 0
        self.fault = FaultCode.NONE
        self.state = PlcState.STOPPED
        self._last_heartbeat: int | None = None
        self._heartbeat_change_s = 0.0
        self._armed = False
        self._prev_control = 0
        self._last_outputs: Mapping[str, float] = {}
        # Stall protection: each drive's torque limit (the inverter's overload x rated torque)
        self._torque_limit_Nm = tuple(getattr(rig.drives, d).overload * getattr(rig.drives, d).rated_torque_Nm
                                      for d in ("hoist", "crowd"))
        self._stalled_since_s: list[float | None] = [None, None]
        self.remote = True  # the mode switch, as last read from the I/O image
        self._run_blocked = False  # back from local: run waits for the bench to clear it once

    # -- pieces of the scan --------------------------------------------------------------------
    def _analog_fault(self, hoist_mA: float, crowd_mA: float) -> FaultCode:
        """NE43 diagnosis of the two analog outputs the PLC is asked to drive (4-20 mA only)."""
        for mA, brk, short in (
            (hoist_mA, FaultCode.HOIST_WIRE_BREAK, FaultCode.HOIST_SHORT),
            (crowd_mA, FaultCode.CROWD_WIRE_BREAK, FaultCode.CROWD_SHORT),
        ):
            state = sig.ne43_state(mA, self.signal)
            if state == sig.NE43_WIRE_BREAK:
                return brk
            if state == sig.NE43_SHORT:
                return short
        return FaultCode.NONE

    def _latch(self, code: FaultCode, now_s: float) -> None:
        if self.fault == FaultCode.NONE:
            log.warning("PLC fault %s (%d) at %.3f s", code.name, int(code), now_s)
            self.fault = code

    def _stall(self, outputs: Mapping[str, float], now_s: float) -> FaultCode:
        """A drive that holds its torque limit and does not turn has stalled: a jammed drum or
        pinion, or a bank it cannot cut. Tripped after plc.stall_s, as an inverter's stall
        protection would, before the motor overheats at standstill."""
        stall_s = self.stall_s
        for w, (drive, code) in enumerate((("hoist", FaultCode.HOIST_STALL), ("crowd", FaultCode.CROWD_STALL))):
            torque = abs(float(outputs.get(f"{drive}_torque_Nm") or 0.0))  # none reported: 0
            speed = abs(float(outputs.get(f"{drive}_speed_rpm") or 0.0))
            # 2 % below the limit: the current loop's lag keeps the torque a hair under it
            stalled = stall_s > 0 and torque >= 0.98 * self._torque_limit_Nm[w] and speed < self.stall_speed_rpm
            if not stalled:
                self._stalled_since_s[w] = None
                continue
            since = self._stalled_since_s[w]
            if since is None:
                self._stalled_since_s[w] = now_s
            elif now_s - since >= stall_s:
                return code
        return FaultCode.NONE

    def _watchdog(self, enable_requested: bool, heartbeat: int, now_s: float) -> None:
        if heartbeat != self._last_heartbeat:
            self._last_heartbeat = heartbeat
            self._heartbeat_change_s = now_s
        if enable_requested and not self._armed:
            self._heartbeat_change_s = now_s  # arming restarts the timer
        self._armed = enable_requested
        if self._armed and now_s - self._heartbeat_change_s > self.watchdog_s:
            self._latch(FaultCode.WATCHDOG, now_s)

    def status_word(self) -> int:
        word = Status.REMOTE if self.remote else 0
        if self.fault == FaultCode.NONE:
            if self.state in (PlcState.READY, PlcState.RUNNING):
                word |= Status.READY
        else:
            word |= Status.FAULT
            if self.fault == FaultCode.WATCHDOG:
                word |= Status.WATCHDOG
            if self.fault in WIRE_FAULTS:
                word |= Status.WIRE_BREAK
        if self.state == PlcState.RUNNING:
            word |= Status.RUNNING
        else:
            word |= Status.STOPPED
        return word

    # -- the scan -------------------------------------------------------------------------------
    def scan(self, command: Setpoints, heartbeat: int, now_s: float) -> ScanResult:
        """One PLC cycle at time now_s (s, monotonic): state machine, watchdog, plant step."""
        self.remote = float(self._last_outputs.get("mode_remote", NO_SWITCH)) >= 0.5
        # In local the bench's control word is not obeyed at all (nor its fault reset).
        cw = int(command.control_word) if self.remote else 0
        reset_edge = bool(cw & Control.FAULT_RESET) and not (self._prev_control & Control.FAULT_RESET)
        self._prev_control = cw
        stop = bool(cw & Control.STOP)
        enable = bool(cw & Control.ENABLE) and not stop
        if not self.remote or not cw & Control.RUN:
            self._run_blocked = not self.remote
        run = enable and bool(cw & Control.RUN) and not self._run_blocked

        if reset_edge and self.fault != FaultCode.NONE:
            log.info("PLC fault %s reset", self.fault.name)
            self.fault = FaultCode.NONE
            self._heartbeat_change_s = now_s  # a reset gives the bench a fresh watchdog period

        self._watchdog(enable, heartbeat, now_s)

        hoist_mA = float(command.hoist_setpoint_mA)
        crowd_mA = float(command.crowd_setpoint_mA)
        if run and self.fault == FaultCode.NONE:
            code = self._analog_fault(hoist_mA, crowd_mA)
            if code != FaultCode.NONE:
                self._latch(code, now_s)

        if self.fault != FaultCode.NONE:
            self.state = PlcState.FAULT
        elif run:
            self.state = PlcState.RUNNING
        elif enable:
            self.state = PlcState.READY
        else:
            self.state = PlcState.STOPPED

        zero = self.signal.zero_mA
        if self.state == PlcState.RUNNING:
            out_h, out_c, drives_on = hoist_mA, crowd_mA, True
        else:
            # Stopped, ready or faulted: analog outputs at the range's zero; drives enabled only
            # when READY (holding at zero speed), disabled when stopped or faulted.
            out_h, out_c, drives_on = zero, zero, self.state == PlcState.READY

        try:
            self.plant.set_inputs(out_h, out_c, enable=drives_on)
            outputs = self.plant.step()
        except Exception as exc:  # the plant is foreign code: any failure is a PLANT fault
            log.error("plant step failed: %s", exc)
            self._latch(FaultCode.PLANT, now_s)
            self.state = PlcState.FAULT
            outputs = self._last_outputs
        if self.plant_fault_mask and int(outputs.get("status_word", 0)) & self.plant_fault_mask:
            self._latch(FaultCode.PLANT, now_s)
            self.state = PlcState.FAULT
        if self.state == PlcState.RUNNING:
            code = self._stall(outputs, now_s)
            if code != FaultCode.NONE:
                self._latch(code, now_s)
                self.state = PlcState.FAULT
        else:
            self._stalled_since_s = [None, None]
        self._last_outputs = outputs
        self.cycle_counter = (self.cycle_counter + 1) & 0xFFFF
        fb = self.feedback(outputs, heartbeat)
        return ScanResult(self.state, out_h, out_c, fb)

    def feedback(self, outputs: Mapping[str, float], heartbeat: int) -> Feedback:
        """Plant outputs + PLC words -> Feedback; every other numeric plant output goes to extra."""

        def get(name: str) -> float:
            v = outputs.get(name, 0.0) if outputs else 0.0
            v = float(v)
            return v if math.isfinite(v) else 0.0

        main = ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N")
        extra = {}
        for k, v in (outputs or {}).items():
            if k in main:
                continue
            try:
                extra[k if k != "status_word" else "plant_status_word"] = float(v)
            except (TypeError, ValueError):
                continue
        return Feedback(
            hoist_speed_rpm=get("hoist_speed_rpm"),
            crowd_speed_rpm=get("crowd_speed_rpm"),
            hoist_force_N=get("hoist_force_N"),
            crowd_force_N=get("crowd_force_N"),
            status_word=self.status_word(),
            fault_code=int(self.fault),
            heartbeat_echo=int(heartbeat) & 0xFFFF,
            cycle_counter=self.cycle_counter,
            extra=extra,
        )
