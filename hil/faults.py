"""Fault injection on a run's timeline, and the check of each fault's expected reaction.

A scenario's `[[faults]]` list (docs/supervision.md has the format): at `at_s` for `duration_s`,
a `kind` with its parameters, and the reaction `expect`ed within `within_s`. Where each kind is
injected:

- signal (offset, gain, stuck, noise, dropout, wire_break) on a setpoint the bench sends or on a
  feedback value it reads: in the runner's cycle (`Injector.setpoints` / `Injector.feedback`);
- bus (latency, jitter, drop, exception, corrupt, disconnect): on the wire, by the Modbus proxy
  (plc_interface/modbus_proxy.py) put between the bench and the PLC;
- PLC: `plc_stop` is another Modbus client writing "control word = STOP" in a loop (the PLC is
  stopped under the bench); `heartbeat_lost` freezes the heartbeat the bench sends; `plc_local`
  turns the PLC's local/remote switch (a digital input of its I/O image) to local;
- plant: `frozen_encoder` holds a motor-speed output of the plant; `brake` drops the plant's
  enable input, so its brakes close under a running PLC; `resistance_spike` (hard rock, a
  boulder) multiplies the digging resistance and `motor_stall` jams a drum or pinion, both
  through the FMU's disturbance inputs (the plant runs in this process behind the emulated PLC
  or the `fmu:` link).

After the run the recording is read back and each expected reaction is a PASS/FAIL check with its
measured reaction time: watchdog_trip, fault_code, setpoints_zero, safe_stop, alarm.
`run_suite` runs each fault of a suite in a run of its own: one JUnit case per fault.
"""

from __future__ import annotations

import json
import logging
import math
import random
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import urlsplit

import numpy as np
from pydantic import Field, ValidationError, model_validator

from planner.errors import UserError
from planner.params import Section
from plc_interface.link import CTRL_STOP, STATUS_RUNNING, STATUS_WATCHDOG, Feedback, Setpoints

log = logging.getLogger(__name__)

SIGNAL_KINDS = ("offset", "gain", "stuck", "noise", "dropout", "wire_break")
BUS_KINDS = ("latency", "jitter", "drop", "exception", "corrupt", "disconnect")
PLC_KINDS = ("plc_stop", "heartbeat_lost", "plc_local")
PLANT_KINDS = ("frozen_encoder", "brake", "resistance_spike", "motor_stall")
KINDS = SIGNAL_KINDS + BUS_KINDS + PLC_KINDS + PLANT_KINDS
# Plant faults that change an FMU input (fmu.variables.DISTURBANCE_INPUTS) while active
DISTURBANCE_KINDS = ("resistance_spike", "motor_stall")
# Faults injected into the PLC's I/O image (the plant in this process): the plant's and the
# PLC's local/remote switch, a digital input of the PLC
IO_KINDS = PLANT_KINDS + ("plc_local",)
REACTIONS = ("watchdog_trip", "fault_code", "setpoints_zero", "safe_stop", "alarm")
FEEDBACK_FIELDS = ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N")
WATCHDOG_FAULT_CODE = 1  # plc_interface.plc_logic.FaultCode.WATCHDOG


class FaultError(UserError, ValueError):
    """A faults list that cannot be used (the message names the file, fault and key)."""


class Fault(Section):
    """One `[[faults]]` entry."""

    name: str = ""
    at_s: Annotated[float, Field(ge=0, le=3600)]
    duration_s: Annotated[float, Field(ge=0, le=3600)] = 0.0
    kind: str
    # signal faults
    target: Literal["setpoint", "feedback"] = "setpoint"
    signal: str = "hoist"  # setpoint: hoist | crowd; feedback: one of FEEDBACK_FIELDS; plant: hoist | crowd
    # offset (mA or the feedback's unit), gain factor, noise standard deviation; resistance_spike:
    # the factor on the digging resistance; motor_stall: the jam torque at the motor shaft, N.m
    value: float = 0.0
    seed: int = 0
    # bus faults (the proxy)
    function_codes: tuple[Annotated[int, Field(ge=1, le=127)], ...] = ()
    registers: tuple[Annotated[int, Field(ge=0, le=65535)], ...] = ()  # [first] or [first, last]
    delay_s: Annotated[float, Field(ge=0, le=10)] = 0.0
    probability: Annotated[float, Field(ge=0, le=1)] = 1.0
    exception_code: Annotated[int, Field(ge=1, le=255)] = 4
    xor_mask: Annotated[int, Field(ge=1, le=0xFFFF)] = 0xFFFF
    count: Annotated[int, Field(ge=0)] = 0  # bus faults: the first n matching requests only (0: all)
    # the expected reaction
    expect: Literal["watchdog_trip", "fault_code", "setpoints_zero", "safe_stop", "alarm"]
    within_s: Annotated[float, Field(gt=0, le=3600)] = 1.0
    code: Annotated[int, Field(ge=0, le=65535)] = 0  # expect = "fault_code": the PLC's fault code
    outcome: str = ""  # expect = "safe_stop": the kind of stop required (late, deviation, link_lost, fault)
    # expect = "alarm": the event kind required ("" = any warning); "safe_stop": the kind of the
    # error event that caused the stop ("" = any)
    event: str = ""

    @model_validator(mode="after")
    def _consistent(self):
        if self.kind == "boulder":
            raise ValueError("kind 'boulder': a boulder on the timeline is a resistance_spike (value = the factor "
                             "on the digging resistance); boulders in the pile are the rig's [plant] section")
        if self.kind not in KINDS:
            raise ValueError(f"kind {self.kind!r} unknown; known: {', '.join(KINDS)}")
        if self.kind in SIGNAL_KINDS:
            allowed = ("hoist", "crowd") if self.target == "setpoint" else FEEDBACK_FIELDS
            if self.signal not in allowed:
                raise ValueError(f"signal {self.signal!r} for a {self.target} fault: use one of {', '.join(allowed)}")
            if self.kind == "wire_break" and self.target != "setpoint":
                raise ValueError("wire_break is a fault of an analog setpoint (target = \"setpoint\")")
        if self.kind in DISTURBANCE_KINDS and not (math.isfinite(self.value) and self.value > 0):
            what = ("the factor on the digging resistance (e.g. 3)" if self.kind == "resistance_spike"
                    else "the jam torque at the motor shaft in N.m (above the drive's torque limit it stalls)")
            raise ValueError(f"value = {self.value:g} for {self.kind}: give {what}, > 0")
        if self.kind in ("frozen_encoder", "motor_stall") and self.signal not in ("hoist", "crowd"):
            raise ValueError(f"signal {self.signal!r} for {self.kind}: use hoist or crowd")
        if len(self.registers) > 2 or (len(self.registers) == 2 and self.registers[0] > self.registers[1]):
            raise ValueError("registers: [first] or [first, last] with first <= last")
        if self.expect == "fault_code" and self.code == 0:
            raise ValueError("expect = \"fault_code\" needs code = the PLC fault code expected (> 0)")
        return self

    @property
    def label(self) -> str:
        return self.name or f"{self.kind} at {self.at_s:g} s"

    def active(self, t_s: float) -> bool:
        return self.at_s <= t_s < self.at_s + self.duration_s

    def bus_fault(self):
        from plc_interface.modbus_proxy import BusFault

        regs = None
        if self.registers:
            regs = (self.registers[0], self.registers[-1])
        return BusFault(self.kind, self.at_s, self.duration_s, tuple(self.function_codes), regs, self.delay_s,
                        self.probability, self.exception_code, self.xor_mask, self.seed, self.count)


def parse_faults(items: list, label: str) -> tuple[Fault, ...]:
    """Validate a `[[faults]]` list; errors name the file, the fault (1-based) and the key."""
    from hil.rig import _format_errors

    if not isinstance(items, (list, tuple)):
        raise FaultError(f"{label}: faults: expected a list of tables ([[faults]])")
    out = []
    for i, item in enumerate(items, start=1):
        try:
            out.append(Fault.model_validate(item))
        except ValidationError as exc:
            raise FaultError(_format_errors(f"{label}: faults[{i}]", exc)) from None
    return tuple(out)


# -- injection in the run ----------------------------------------------------------------------

class _StopWriter:
    """Another Modbus client writing "control word = STOP" (function 6) every few ms, from go().

    It connects when it is made (at cycle 0) and waits: connecting is not part of the fault, and a
    connect on a busy machine (a thread, a socket, pymodbus) took part of the reaction window."""

    def __init__(self, host: str, port: int, unit: int, register: int, every_s: float = 0.005):
        self.target = (host, port, unit, register)
        self.every_s = every_s
        self.writes = 0
        self._go = threading.Event()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="plc-stop-writer", daemon=True)
        self._thread.start()

    def go(self) -> None:
        self._go.set()

    def _loop(self) -> None:
        from pymodbus.client import ModbusTcpClient

        host, port, unit, register = self.target
        client = ModbusTcpClient(host, port=port, timeout=0.2)
        try:
            client.connect()
            while not self._go.wait(0.05):
                if self._done.is_set():
                    return
            while not self._done.is_set():
                try:
                    client.write_register(register, CTRL_STOP, device_id=unit)
                    self.writes += 1
                except Exception as exc:  # another client's trouble is not the run's
                    log.debug("stop writer: %s", exc)
                self._done.wait(self.every_s)
        finally:
            client.close()

    def stop(self) -> None:
        self._done.set()
        self._go.set()
        self._thread.join(5)


class _FaultyPlant:
    """The plant with its faults applied: `brake` to its enable input, `resistance_spike` and
    `motor_stall` to its disturbance inputs, `frozen_encoder` to its outputs (what the PLC reads)."""

    def __init__(self, plant, injector: Injector):
        self._plant, self._inj = plant, injector
        self._held: dict[int, float] = {}
        self._disturbances: dict[str, float] = {}  # as last sent to the plant

    def disturbances(self, t_s: float) -> dict[str, float]:
        """The FMU's disturbance inputs at t_s: spikes multiply, jams on one drive add."""
        values = {"resistance_factor": 1.0, "hoist_jam_torque_Nm": 0.0, "crowd_jam_torque_Nm": 0.0}
        for f in self._inj.faults:
            if not f.active(t_s):
                continue
            if f.kind == "resistance_spike":
                values["resistance_factor"] *= f.value
            elif f.kind == "motor_stall":
                values[f"{f.signal}_jam_torque_Nm"] += f.value
        return values

    def set_inputs(self, hoist_setpoint_mA: float, crowd_setpoint_mA: float, enable: bool = True) -> None:
        t = self._inj.now_s
        # The plant has one enable for both drives: without it the FMU closes the brakes and
        # holds the motors at zero speed, whatever the PLC commands.
        braked = any(f.kind == "brake" and f.active(t) for f in self._inj.faults)
        self._plant.set_inputs(hoist_setpoint_mA, crowd_setpoint_mA, enable=enable and not braked)
        if any(f.kind in DISTURBANCE_KINDS for f in self._inj.faults):
            values = self.disturbances(t)
            changed = {k: v for k, v in values.items() if self._disturbances.get(k) != v}
            if changed:  # only on a change: the FMU holds an input until it is set again
                self._plant.set_disturbances(changed)
                self._disturbances.update(changed)

    def step(self) -> Mapping[str, float]:
        out = self._plant.step()
        t = self._inj.now_s
        changed = None
        if any(f.kind == "plc_local" and f.active(t) for f in self._inj.faults):
            changed = dict(out)
            changed["mode_remote"] = 0.0  # the PLC reads its mode switch from this image
        for i, f in enumerate(self._inj.faults):
            if f.kind != "frozen_encoder":
                continue
            name = f"{f.signal}_speed_rpm"
            if f.active(t):
                held = self._held.setdefault(i, float(out[name]))
                changed = changed or dict(out)
                changed[name] = held
            else:
                self._held.pop(i, None)
        return out if changed is None else changed

    def __getattr__(self, name):
        return getattr(self._plant, name)


class Injector:
    """Applies a run's faults at the runner's hooks; starts and stops the PLC-side actors.

    The runner calls start() at cycle 0, tick(t_s) at the start of every cycle, setpoints(),
    heartbeat_frozen() and feedback() in it, and finish() at the end. Bus faults are the proxy's.
    """

    def __init__(self, faults, rig, *, plc_url: str | None = None, cycle_s: float | None = None):
        self.faults = tuple(faults)
        self.rig = rig
        self.plc_url = plc_url
        self.cycle_s = cycle_s or rig.plc.cycle_s
        self.now_s = -1.0  # before the run: no fault is active
        self.t0_ns: int | None = None
        self.events: list[tuple[str, str]] = []
        self._state: dict[int, str] = {}
        self._held: dict[int, float] = {}
        self._rngs = {i: random.Random(f.seed * 7919 + i) for i, f in enumerate(self.faults)}
        self._actors: dict[int, Any] = {}

    def check_link(self, plc_url: str) -> None:
        """Say now, before the run, if a fault cannot be injected through this PLC's link."""
        self.plc_url = plc_url
        for f in self.faults:
            if f.kind == "plc_stop" and not plc_url.startswith("modbus-tcp://"):
                raise FaultError(f"fault {f.label!r}: plc_stop needs a Modbus TCP PLC (another client writes its "
                                 f"control word); the link is {plc_url}")

    # -- the runner's hooks -------------------------------------------------------------------
    def start(self, t0_ns: int) -> None:
        self.t0_ns = t0_ns
        for i, f in enumerate(self.faults):
            if f.kind == "plc_stop":  # connected now, writing from at_s
                parts = urlsplit(self.plc_url)
                self._actors[i] = _StopWriter(parts.hostname, parts.port or 502, self.rig.plc.unit_id,
                                              self.rig.registers.control_word)

    def tick(self, t_s: float) -> list[tuple[str, str]]:
        """Activate and clear faults at t_s; returns the (kind, message) events to record."""
        self.now_s = t_s
        events = []
        for i, f in enumerate(self.faults):
            on = f.active(t_s) or (f.duration_s == 0 and f.at_s <= t_s and self._state.get(i) is None)
            state = self._state.get(i)
            if on and state is None:
                self._state[i] = "on"
                events.append(("fault_injected", f"fault {f.label!r} ({f.kind}) injected at t = {t_s:.3f} s "
                               f"for {f.duration_s:g} s; expected: {f.expect} within {f.within_s:g} s"))
                if f.kind == "plc_stop":
                    self._actors[i].go()
            elif state == "on" and not f.active(t_s):
                self._state[i] = "off"
                self._stop_actor(i)
                events.append(("fault_cleared", f"fault {f.label!r} ({f.kind}) cleared at t = {t_s:.3f} s"))
        self.events.extend(events)
        return events

    def _stop_actor(self, i: int) -> None:
        actor = self._actors.pop(i, None)
        if actor is not None:
            actor.stop()

    def finish(self) -> None:
        for i in list(self._actors):
            self._stop_actor(i)

    def _signal(self, i: int, f: Fault, value: float, zero: float) -> float:
        if f.kind == "offset":
            return value + f.value
        if f.kind == "gain":
            return value * f.value
        if f.kind == "stuck":
            return self._held.setdefault(i, value)
        if f.kind == "noise":
            return value + self._rngs[i].gauss(0.0, f.value)
        if f.kind == "dropout":
            return zero
        if f.kind == "wire_break":
            return 0.0  # no current at all: below the NE43 fault band with 4-20 mA
        return value

    def _signal_faults(self, target: str, t_s: float):
        for i, f in enumerate(self.faults):
            if f.kind in SIGNAL_KINDS and f.target == target:
                if f.active(t_s):
                    yield i, f
                else:
                    self._held.pop(i, None)

    def setpoints(self, t_s: float, sp: Setpoints) -> Setpoints:
        values = {"hoist": sp.hoist_setpoint_mA, "crowd": sp.crowd_setpoint_mA}
        faulty = False
        for i, f in self._signal_faults("setpoint", t_s):
            values[f.signal] = self._signal(i, f, values[f.signal], self.rig.signal.zero_mA)
            faulty = True
        if not faulty:
            return sp
        top = self.rig.plc.setpoint_max_mA  # what the register can carry: a fault saturates, as a PLC would
        h, c = (min(top, max(0.0, v)) for v in (values["hoist"], values["crowd"]))
        return replace(sp, hoist_setpoint_mA=h, crowd_setpoint_mA=c)

    def heartbeat_frozen(self, t_s: float) -> bool:
        return any(f.kind == "heartbeat_lost" and f.active(t_s) for f in self.faults)

    def feedback(self, t_s: float, fb: Feedback) -> Feedback:
        changes = {}
        for i, f in self._signal_faults("feedback", t_s):
            changes[f.signal] = self._signal(i, f, changes.get(f.signal, getattr(fb, f.signal)), 0.0)
        return replace(fb, **changes) if changes else fb

    # -- what the plant and the bus need ------------------------------------------------------
    def wrap_plant_factory(self, factory: Callable[[], Any]) -> Callable[[], Any]:
        """A plant factory whose plant applies this run's plant faults."""
        if not any(f.kind in IO_KINDS for f in self.faults):
            return factory

        def make():
            made = factory()
            if hasattr(made, "__enter__"):
                return _PlantContext(made, self)
            return _FaultyPlant(made, self)

        return make

    def bus_faults(self) -> list:
        return [f.bus_fault() for f in self.faults if f.kind in BUS_KINDS]


class _PlantContext:
    def __init__(self, cm, injector):
        self._cm, self._inj = cm, injector

    def __enter__(self):
        return _FaultyPlant(self._cm.__enter__(), self._inj)

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc)


# -- checking the reactions ----------------------------------------------------------------------

@dataclass
class Verdict:
    """The check of one fault's expected reaction."""

    fault: Fault
    passed: bool | None  # None: not applicable to this link (skipped, with the reason)
    message: str
    reaction_s: float | None = None  # from at_s to the reaction
    run_outcome: str = ""

    def as_dict(self) -> dict:
        return {"name": self.fault.label, "kind": self.fault.kind, "at_s": self.fault.at_s,
                "duration_s": self.fault.duration_s, "expect": self.fault.expect, "within_s": self.fault.within_s,
                "passed": self.passed, "reaction_s": self.reaction_s, "message": self.message,
                "run_outcome": self.run_outcome}


def _first_feedback(fb: dict, lo: float, hi: float, pred) -> float | None:
    t = fb.get("t_s")
    if t is None:
        return None
    for i in range(len(t)):
        if lo <= t[i] <= hi and pred(i):
            return float(t[i])
    return None


def _schedule_time_of(rec, at_s: float, lateness_budget_s: float) -> float:
    """The schedule time of the first cycle that started (less than two cycles before) `at_s`
    after cycle 0's actual start, the proxy's clock. Without timing: up to the lateness budget
    early."""
    timing = rec.timing
    sched, late = timing.get("scheduled_s"), timing.get("lateness_s")
    if sched is None or late is None or not len(sched):
        return at_s - lateness_budget_s
    started = np.asarray(sched) + np.asarray(late) - float(late[0])
    # The proxy's t = 0 is cycle 0's run write, a request or two after that cycle started, and
    # a cycle's requests follow its start: two cycles of slack either way.
    cycle_s = float(np.median(np.diff(sched))) if len(sched) > 1 else 0.0
    i = int(np.searchsorted(started, at_s - 2 * cycle_s - 1e-9))
    # Not there: the run stopped before; the window opens at its last cycle.
    return float(sched[min(i, len(sched) - 1)])


def check_reaction(fault: Fault, rec, outcome: str, lateness_budget_s: float = 0.0) -> Verdict:
    """PASS/FAIL of one fault's expected reaction, from the recording read back.

    Times are the run's schedule (t_s of the recorded cycles). A bus fault is on the proxy's
    clock, which started with cycle 0 and runs ahead of the schedule by the run's lateness: its
    window opens at the first cycle that started at or after at_s on that clock (from /timing),
    and closes within_s later."""
    lo = fault.at_s
    if fault.kind in BUS_KINDS:
        lo = _schedule_time_of(rec, fault.at_s, lateness_budget_s)
    hi = lo + fault.within_s
    fb = rec.feedback
    sw = np.asarray(fb.get("status_word", []), dtype=np.int64)  # read back as float columns
    code = np.asarray(fb.get("fault_code", []), dtype=np.int64)
    events = rec.events
    stop = next((e for e in events if e["kind"] == "stop"), None)
    stop_t = float(stop["t_s"]) if stop is not None and stop.get("t_s") is not None else None
    stopped_in = outcome != "finished" and stop_t is not None and lo <= stop_t <= hi + 1e-9
    t = None
    what = fault.expect
    if what == "watchdog_trip":
        t = _first_feedback(fb, lo, hi, lambda i: sw[i] & STATUS_WATCHDOG or code[i] == WATCHDOG_FAULT_CODE)
        detail = "the PLC reported its watchdog tripped"
    elif what == "fault_code":
        t = _first_feedback(fb, lo, hi, lambda i: code[i] == fault.code)
        detail = f"the PLC reported fault code {fault.code}"
    elif what == "setpoints_zero":
        t = _first_feedback(fb, lo, hi, lambda i: not sw[i] & STATUS_RUNNING)
        if t is None and stopped_in:
            t = stop_t
        detail = "the PLC stopped driving (not RUNNING) or the bench sent zero setpoints"
    elif what == "safe_stop":
        # with `event`: stopped for that reason (the error event that caused the stop)
        cause = not fault.event or any(e["kind"] == fault.event and e["level"] == "error" and e.get("t_s") is not None
                                       and lo <= float(e["t_s"]) <= hi + 1e-9 for e in events)
        if stopped_in and (not fault.outcome or fault.outcome == outcome) and cause:
            t = stop_t
        detail = f"the run stopped safely ({fault.outcome or 'any stop'}{', on ' + fault.event if fault.event else ''})"
    else:  # alarm: an alarm in the window, and no stop because of it
        alarm = next((e for e in events if e["level"] == "warning" and (not fault.event or e["kind"] == fault.event)
                      and e.get("t_s") is not None and lo <= float(e["t_s"]) <= hi), None)
        if alarm is not None and not stopped_in:
            t = float(alarm["t_s"])
        detail = f"an alarm ({fault.event or 'any warning'}) and the run went on"
    if t is not None:
        took = max(0.0, t - lo)
        return Verdict(fault, True, f"{detail} {took:.3f} s after the fault (limit {fault.within_s:g} s)",
                       took, outcome)
    seen = ", ".join(sorted({f"{e['kind']}@{float(e['t_s']):.2f}" for e in events
                             if e["level"] != "info" and e.get("t_s") is not None})) or "no alarm or stop"
    return Verdict(fault, False, f"expected: {detail} within {fault.within_s:g} s of t = {lo:.3g} s; "
                   f"run {outcome}; seen: {seen}", None, outcome)


# -- running faults ------------------------------------------------------------------------------

EMULATED = "emulated-plc"  # `hil faults` default: an emulated PLC with the FMU, started per case


def unguarded_plc_kwargs() -> dict:
    """EmulatedPLC keywords for a PLC that lets every client write, as most real PLCs do.

    An emulated PLC that guards its control (one writing client at a time) would refuse a second
    writer itself; the fault suite tests the bench's own supervision, which a real PLC without
    that guard relies on."""
    import inspect

    from plc_interface.emulated_plc import EmulatedPLC

    return {"shared_control": True} if "shared_control" in inspect.signature(EmulatedPLC).parameters else {}


@dataclass
class FaultRun:
    session: Any  # hil.session.SessionResult
    verdicts: list[Verdict]
    applied: dict = field(default_factory=dict)  # proxy: requests each bus fault acted on


def run_with_faults(scenario, faults, out_dir: Path, *, planned=None, progress: bool = False,
                    report: bool = True) -> FaultRun:
    """One run of `scenario` with `faults` injected; then every fault's reaction checked.

    scenario.link may be EMULATED (an emulated PLC on 127.0.0.1 with the FMU, in this process),
    fmu: or a Modbus TCP URL. Bus faults put the Modbus proxy in front of the PLC."""
    from hil.session import make_plan, run_session
    from logs.reader import read_recording
    from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if planned is None:
        planned = make_plan(scenario, out)
    rig = scenario.rig
    bus = [f for f in faults if f.kind in BUS_KINDS]
    injector = Injector(faults, rig, cycle_s=scenario.cycle_s)
    plc = proxy = None
    link_url, link_kwargs = scenario.link, {}
    try:
        if link_url == EMULATED:
            from plc_interface.emulated_plc import EmulatedPLC

            factory = fmu_plant_factory(rig, None, planned.surface, planned.start_yz_m)
            plc = EmulatedPLC(rig, injector.wrap_plant_factory(factory), plant_fault_mask=fmu_fault_mask(),
                              **unguarded_plc_kwargs()).start()
            # The PLC shares this process (and its GIL) with the runner and the proxy: twice the
            # rig's timeout, still below the watchdog, so a busy machine does not fail the open.
            timeout_s = min(2 * rig.plc.timeout_s, 0.5 * rig.plc.watchdog_s / (rig.plc.retries + 1))
            link_url = f"{plc.url}&timeout={timeout_s:g}"
        elif link_url.startswith("fmu"):
            path = link_url.split(":", 1)[1].removeprefix("//") or None
            factory = fmu_plant_factory(rig, path, planned.surface, planned.start_yz_m, step_s=scenario.cycle_s)
            link_kwargs["plant_factory"] = injector.wrap_plant_factory(factory)
        elif any(f.kind in IO_KINDS for f in faults):
            return FaultRun(None, [Verdict(f, None, f"a plant fault or the PLC's mode switch needs the plant and "
                                           f"the PLC's I/O image in this process (fmu: or {EMULATED}); the link is "
                                           f"{link_url}") for f in faults])
        if bus and not link_url.startswith("modbus-tcp://"):
            return FaultRun(None, [Verdict(f, None, f"a bus fault needs a Modbus TCP link (the proxy goes between "
                                           f"bench and PLC); the link is {link_url}") for f in faults])
        injector.check_link(link_url)
        if bus:
            from plc_interface.modbus_proxy import ModbusProxy

            parts = urlsplit(link_url)
            proxy = ModbusProxy(parts.hostname, parts.port or 502, injector.bus_faults(),
                                control_word_register=rig.registers.control_word).start()
            link_url = proxy.url + (f"?{parts.query}" if parts.query else "")
        result = run_session(replace(scenario, link=link_url), out, planned=planned, progress=progress,
                             faults=injector, link_kwargs=link_kwargs, report=report)
    finally:
        if proxy is not None:
            proxy.stop()
        if plc is not None:
            plc.stop()
    rec = read_recording(result.recording)
    verdicts = [check_reaction(f, rec, result.run.outcome, rig.supervision.lateness_budget_s) for f in faults]
    (out / "faults.json").write_text(json.dumps({"recording": str(result.recording), "run_outcome": result.run.outcome,
                                                 "faults": [v.as_dict() for v in verdicts]}, indent=2) + "\n")
    return FaultRun(result, verdicts, dict(proxy.applied) if proxy is not None else {})


def builtin_suite_path() -> Path:
    return Path(str(resources.files("hil").joinpath("fault_suite.toml")))


def run_suite(suite_path: str | Path | None, out_dir: str | Path, *, link: str | None = None,
              realtime: bool | None = None, progress: bool = False, only: list[str] | None = None,
              planned=None) -> list[Verdict]:
    """Run each fault of a suite (a scenario with `[[faults]]`) in a run of its own; write
    faults.json and junit.xml (one case per fault) into out_dir. `planned` (hil.session.Planned)
    skips planning the suite's dig."""
    from hil.scenario import load_scenario
    from hil.session import make_plan
    from logs.junit import write_cases

    path = Path(suite_path) if suite_path else builtin_suite_path()
    scenario = load_scenario(path, link=link, realtime=realtime)
    if not scenario.faults:
        raise FaultError(f"{path}: no [[faults]] to run")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if only:
        unknown = sorted(set(only) - {f.label for f in scenario.faults})
        if unknown:
            raise FaultError(f"{path}: no fault named {', '.join(map(repr, unknown))}; the suite has: "
                             + ", ".join(repr(f.label) for f in scenario.faults))
    if planned is None:
        planned = make_plan(scenario, out)
    verdicts: list[Verdict] = []
    for n, fault in enumerate(scenario.faults, start=1):
        if only and fault.label not in only:
            continue
        case_dir = out / f"{n:02d}-{_slug(fault.label)}"
        t0 = time.monotonic()
        # The run ends when the fault's reaction window has closed: later cycles decide nothing.
        end_s = fault.at_s + fault.within_s + 0.2
        case = replace(scenario, duration_s=min(scenario.duration_s, end_s) if scenario.duration_s else end_s)
        run = run_with_faults(case, [fault], case_dir, planned=planned, progress=progress, report=False)
        v = run.verdicts[0]
        log.info("fault %s: %s in %.1f s", fault.label, v.passed, time.monotonic() - t0)
        verdicts.append(v)
    (out / "faults.json").write_text(json.dumps({"suite": str(path), "link": scenario.link,
                                                 "faults": [v.as_dict() for v in verdicts]}, indent=2) + "\n")
    write_cases("hil.faults", scenario.name, [
        (v.fault.label, v.message if v.passed is False else None, v.message if v.passed is None else None,
         v.message) for v in verdicts], out / "junit.xml")
    return verdicts


def _slug(text: str) -> str:
    s = "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-")
    while "--" in s:
        s = s.replace("--", "-")
    return s[:40] or "fault"


def verdict_line(v: Verdict) -> str:
    status = {True: "PASS", False: "FAIL", None: "N/A"}[v.passed]
    took = f"{v.reaction_s:6.3f} s" if v.reaction_s is not None else "      -"
    return f"  {status:4}  {v.fault.label:34} {v.fault.expect:15} {took}  {v.message}"

