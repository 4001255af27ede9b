"""The JSON schemas of a run recording's channels and the JSON encoding of their messages.

One channel per subsystem, one message per subsystem per tick (docs/recording.md): `/plan` (the
planned reference, one message per planned sample), `/setpoint` (what was sent), `/feedback`
(what came back), `/timing` (the cycle clock) and `/events` (state changes, faults, trips).
Foxglove plots these by field path (`/feedback.hoist_speed_rpm`); it needs an object root, one
type per property and no NaN, so every number may also be `null` and NaN/inf become null.
"""

from __future__ import annotations

import math
from typing import Any

import orjson

from planner.profile import REQUIRED

TOPICS = ("/plan", "/setpoint", "/feedback", "/timing", "/events")

_NUM = {"type": ["number", "null"]}
_INT = {"type": "integer"}
_TIMESTAMP = {
    "type": "object",
    "title": "time",
    "description": "log time as seconds and nanoseconds since the Unix epoch",
    "properties": {"sec": _INT, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
    "required": ["sec", "nsec"],
}


def _schema(title: str, description: str, props: dict[str, Any], extra_numbers: bool = False) -> dict:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": {"timestamp": _TIMESTAMP, **props},
        "required": ["timestamp", *props],
        # /plan carries every numeric column of the profile (rope_speed_m_s, teeth_y_m, ...).
        "additionalProperties": _NUM if extra_numbers else False,
    }


PLAN_FIELDS = REQUIRED[1:]  # the profile's required columns after time_s (which is t_s here)
SETPOINT_FIELDS = ("cycle", "t_s", "hoist_setpoint_mA", "crowd_setpoint_mA", "control_word", "heartbeat")
FEEDBACK_FIELDS = (
    "cycle",
    "t_s",
    "hoist_speed_rpm",
    "crowd_speed_rpm",
    "hoist_force_N",
    "crowd_force_N",
    "status_word",
    "fault_code",
    "heartbeat_echo",
    "cycle_counter",
)
TIMING_FIELDS = ("cycle", "scheduled_s", "lateness_s", "write_rtt_s", "read_rtt_s", "work_s", "overrun")
EVENT_FIELDS = ("t_s", "level", "kind", "message")
LEVELS = ("info", "warning", "error")

_INTEGER_FIELDS = {"cycle", "control_word", "heartbeat", "status_word", "fault_code", "heartbeat_echo", "cycle_counter"}


def _typed(names: tuple[str, ...]) -> dict[str, Any]:
    return {n: (_INT if n in _INTEGER_FIELDS else _NUM) for n in names}


SCHEMAS: dict[str, dict] = {
    "/plan": _schema(
        "shovel_hil.Plan",
        "one planned sample: setpoints and the planned reference (speeds, theoretical forces)",
        {"t_s": _NUM, **_typed(PLAN_FIELDS)},
        extra_numbers=True,
    ),
    "/setpoint": _schema("shovel_hil.Setpoint", "the setpoints written to the link in one cycle", _typed(SETPOINT_FIELDS)),
    "/feedback": _schema(
        "shovel_hil.Feedback",
        "what the link read back in one cycle; extra holds link-specific values",
        {**_typed(FEEDBACK_FIELDS), "extra": {"type": "object", "additionalProperties": _NUM}},
    ),
    "/timing": _schema(
        "shovel_hil.Timing",
        "the cycle clock: schedule, lateness, round trips, work time, overrun",
        {**_typed(TIMING_FIELDS[:-1]), "overrun": {"type": "boolean"}},
    ),
    "/events": _schema(
        "shovel_hil.Event",
        "a state change, fault or trip",
        {
            "t_s": _NUM,
            "level": {"type": "string", "enum": list(LEVELS)},
            "kind": {"type": "string"},
            "message": {"type": "string"},
        },
    ),
}


def timestamp(log_time_ns: int) -> dict[str, int]:
    """{sec, nsec} of a log time in ns (JavaScript loses integer precision above 2**53)."""
    sec, nsec = divmod(int(log_time_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def sanitise(value: Any) -> Any:
    """NaN and +-inf -> None (JSON has neither), numpy scalars -> Python numbers, recursively."""
    if isinstance(value, dict):
        return {str(k): sanitise(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [sanitise(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if hasattr(value, "item"):  # numpy scalar
        return sanitise(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def encode(message: dict[str, Any]) -> bytes:
    """JSON bytes of a message (orjson: a few times faster than `json`, which matters at a 1 ms
    cycle; it writes NaN and ±inf as null and numpy scalars as numbers). Only a message orjson
    refuses (non-str keys, odd types) takes the slower, sanitising path."""
    try:
        return orjson.dumps(message, option=_OPTIONS)
    except TypeError:
        return orjson.dumps(sanitise(message), option=_OPTIONS | orjson.OPT_NON_STR_KEYS, default=str)
