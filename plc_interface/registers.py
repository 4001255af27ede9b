"""The PLC section and the Modbus register map of the rig file (documented in docs/registers.md).

Addresses are 0-based PDU addresses. Holding registers go bench -> PLC, input registers PLC ->
bench; float32 values take two consecutive registers in the stated word order.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from planner.params import Section

Addr = Annotated[int, Field(ge=0, le=65535)]

HOLDING = ("hoist_setpoint_uA", "crowd_setpoint_uA", "control_word", "heartbeat")
INPUT_FLOAT32 = ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N")
INPUT_UINT16 = ("status_word", "fault_code", "heartbeat_echo", "cycle_counter")


class Plc(Section):
    """PLC cycle, watchdog and Modbus client settings."""

    cycle_s: Annotated[float, Field(ge=0.0005, le=1.0)]
    watchdog_s: Annotated[float, Field(gt=0, le=60)]
    unit_id: Annotated[int, Field(ge=0, le=247)]
    timeout_s: Annotated[float, Field(gt=0, le=60)]
    retries: Annotated[int, Field(ge=0, le=10)]


class RegisterMap(Section):
    """Register addresses; overlapping or out-of-range registers are rejected at load."""

    word_order: Literal["big", "little"]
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

    @model_validator(mode="after")
    def _no_overlap(self):
        def check(names_widths):
            used: dict[int, str] = {}
            for name, width in names_widths:
                start = getattr(self, name)
                if start + width - 1 > 65535:
                    raise ValueError(f"{name}: register {start} + {width} runs past 65535")
                for a in range(start, start + width):
                    if a in used:
                        raise ValueError(f"{name}: register {a} overlaps {used[a]}")
                    used[a] = name

        check([(n, 1) for n in HOLDING])
        check([(n, 2) for n in INPUT_FLOAT32] + [(n, 1) for n in INPUT_UINT16])
        return self
