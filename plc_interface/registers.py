"""The PLC section and the Modbus register map of the rig file (documented in docs/registers.md).

Addresses are 0-based PDU addresses. Holding registers go bench -> PLC, input registers PLC ->
bench. The four measured values (speeds, forces) are float32 by default, two consecutive
registers in the stated word order; a PLC that publishes scaled integers instead is described by
`feedback_type` and `feedback_scale`. Setpoints are written in microamps (uint16) or in the
analog-output counts of the PLC (`setpoint_unit = "counts"`, scaled by planner/signal.py).
Optional extra input registers carry further plant outputs (teeth pose, volume) as float32.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from planner.params import Section

Addr = Annotated[int, Field(ge=0, le=65535)]

HOLDING = ("hoist_setpoint_uA", "crowd_setpoint_uA", "control_word", "heartbeat")
INPUT_MEASURED = ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N")
INPUT_FLOAT32 = INPUT_MEASURED  # the default type of the measured values
INPUT_UINT16 = ("status_word", "fault_code", "heartbeat_echo", "cycle_counter")

# Width in registers of each feedback type.
TYPE_WIDTH = {"float32": 2, "int32": 2, "int16": 1}

# Names a register map may list in `extra_inputs` (outputs of the plant an emulated PLC can
# publish; a real PLC publishes whatever its program maps there).
EXTRA_INPUT_NAMES = (
    "teeth_y_m",
    "teeth_z_m",
    "volume_m3",
    "fill_factor",
    "hoist_torque_Nm",
    "crowd_torque_Nm",
    "hoist_energy_J",  # load side, Eq. 15
    "crowd_energy_J",  # load side, Eq. 16
    "hoist_shaft_energy_J",
    "crowd_shaft_energy_J",
    "hoist_electrical_energy_J",
    "crowd_electrical_energy_J",
)


class Plc(Section):
    """PLC cycle, watchdog and Modbus client settings."""

    cycle_s: Annotated[float, Field(ge=0.0005, le=1.0)]
    watchdog_s: Annotated[float, Field(gt=0, le=60)]
    unit_id: Annotated[int, Field(ge=0, le=255)]  # 255: Modbus TCP's "no gateway" unit
    timeout_s: Annotated[float, Field(gt=0, le=60)]
    retries: Annotated[int, Field(ge=0, le=10)]
    setpoint_max_mA: Annotated[float, Field(gt=0, le=65.535)] = 24.0
    # Stall protection: a drive at its torque limit below this speed for longer than stall_s has
    # stalled (a jammed drum or pinion, a boulder it cannot push through): fault 7/8. 0 s: off.
    stall_s: Annotated[float, Field(ge=0, le=60)] = 0.5
    stall_speed_rpm: Annotated[float, Field(gt=0, le=10000)] = 50.0

    @model_validator(mode="after")
    def _timeout_below_watchdog(self):
        # A request the link waits for longer than the watchdog trips the PLC before the bench
        # knows anything is wrong: the run would end as a PLC fault, not as the link problem.
        worst_s = self.timeout_s * (self.retries + 1)
        if worst_s >= self.watchdog_s:
            raise ValueError(f"timeout_s {self.timeout_s:g} s x {self.retries + 1} attempt(s) = {worst_s:g} s must be "
                             f"below watchdog_s {self.watchdog_s:g} s")
        return self


class RegisterMap(Section):
    """Register addresses and types; overlapping or out-of-range registers are rejected at load."""

    word_order: Literal["big", "little"]
    setpoint_unit: Literal["uA", "counts"] = "uA"
    feedback_type: Literal["float32", "int32", "int16"] = "float32"
    feedback_scale: Annotated[float, Field(gt=0, le=1e6)] = 1.0
    force_scale: Annotated[float, Field(ge=0, le=1e6)] = 0.0  # counts per N; 0: feedback_scale
    feedback_table: Literal["input", "holding"] = "input"
    hoist_setpoint_uA: Addr
    crowd_setpoint_uA: Addr
    control_word: Addr
    heartbeat: Addr
    hoist_speed_rpm: Addr
    crowd_speed_rpm: Addr
    hoist_force_N: Addr
    crowd_force_N: Addr
    status_word: Addr
    fault_code: Addr
    heartbeat_echo: Addr
    cycle_counter: Addr
    extra_inputs: tuple[str, ...] = ()
    extra_inputs_start: Addr = 12

    def scale_of(self, name: str) -> float:
        """Register counts per unit of a measured value (integer feedback types only)."""
        if name.endswith("_force_N") and self.force_scale > 0:
            return self.force_scale
        return self.feedback_scale

    def holding_layout(self) -> list[tuple[str, int, int]]:
        """(name, address, width) of every holding register, by address."""
        return sorted(((n, getattr(self, n), 1) for n in HOLDING), key=lambda t: t[1])

    def core_feedback_layout(self) -> list[tuple[str, int, int]]:
        """(name, address, width) of the core feedback (speeds, forces, status words), by address."""
        w = TYPE_WIDTH[self.feedback_type]
        out = [(n, getattr(self, n), w) for n in INPUT_MEASURED]
        out += [(n, getattr(self, n), 1) for n in INPUT_UINT16]
        return sorted(out, key=lambda t: t[1])

    def extra_layout(self) -> list[tuple[str, int, int]]:
        """(name, address, width) of the optional extras (float32 each), by address."""
        return [(n, self.extra_inputs_start + 2 * i, 2) for i, n in enumerate(self.extra_inputs)]

    def input_layout(self) -> list[tuple[str, int, int]]:
        """(name, address, width) of every feedback value (core and extras), by address; they live
        in the input registers, or in the holding registers with feedback_table = "holding"."""
        return sorted(self.core_feedback_layout() + self.extra_layout(), key=lambda t: t[1])

    def without_extras(self) -> RegisterMap:
        """The same map with no extras (what a PLC that serves only the core map is read with)."""
        return self.model_copy(update={"extra_inputs": ()})

    @model_validator(mode="after")
    def _no_overlap(self):
        unknown = [n for n in self.extra_inputs if n not in EXTRA_INPUT_NAMES]
        if unknown:
            raise ValueError(f"extra_inputs: unknown {unknown}; known: {', '.join(EXTRA_INPUT_NAMES)}")
        if len(set(self.extra_inputs)) != len(self.extra_inputs):
            raise ValueError("extra_inputs: a name is listed twice")

        def check(kind, layout):
            used: dict[int, str] = {}
            for name, start, width in layout:
                if start + width - 1 > 65535:
                    raise ValueError(f"{kind} {name}: register {start} + {width} runs past 65535")
                for a in range(start, start + width):
                    if a in used:
                        raise ValueError(f"{kind} {name}: register {a} overlaps {used[a]}")
                    used[a] = name

        if self.feedback_table == "holding":
            # One table carries both directions (an S7 MB_SERVER data block): no overlap across them.
            check("holding register", self.holding_layout() + self.input_layout())
        else:
            check("holding register", self.holding_layout())
            check("input register", self.input_layout())
        return self
