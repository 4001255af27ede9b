"""The setpoint profile: what the planner hands to the PLC, one row per PLC cycle.

Columns (units in the names): the two analog references the PLC sends, and the planned
reference the HIL comparison needs (motor speeds, theoretical forces, rope and handle speeds,
teeth pose, loaded volume). `setpoints.csv` is this table; `read_csv` names the file and column
of anything it cannot use.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.errors import UserError

REQUIRED = (
    "time_s",
    "hoist_setpoint_mA",
    "crowd_setpoint_mA",
    "hoist_speed_rpm",
    "crowd_speed_rpm",
    "hoist_force_N",
    "crowd_force_N",
)


class ProfileError(UserError, ValueError):
    """A setpoint table that cannot be used (the message names the file, row or column)."""


@dataclass(frozen=True)
class SetpointProfile:
    columns: dict[str, np.ndarray]
    cycle_s: float
    meta: dict = field(default_factory=dict)  # method, V_m3, fill_factor, ... from the plan

    def __post_init__(self):
        missing = [c for c in REQUIRED if c not in self.columns]
        if missing:
            raise ProfileError(f"setpoint profile: missing columns {', '.join(missing)}")
        n = {len(v) for v in self.columns.values()}
        if len(n) != 1:
            raise ProfileError("setpoint profile: columns differ in length")

    def __len__(self) -> int:
        return len(self.columns["time_s"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def time_s(self) -> np.ndarray:
        return self.columns["time_s"]

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1]) if len(self) else 0.0

    def write_csv(self, path: str | Path) -> Path:
        path = Path(path)
        names = list(REQUIRED) + [c for c in self.columns if c not in REQUIRED]
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            cols = [self.columns[c] for c in names]
            for i in range(len(self)):
                w.writerow([f"{float(c[i]):.6g}" for c in cols])
        return path

    @classmethod
    def read_csv(cls, path: str | Path, meta: dict | None = None) -> SetpointProfile:
        path = Path(path)
        try:
            # utf-8-sig: a table saved from a spreadsheet starts with a byte-order mark, which
            # would otherwise glue itself to "time_s" and hide the column
            with path.open(newline="", encoding="utf-8-sig") as f:
                rows = list(csv.reader(f))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:  # missing, binary, not CSV
            raise ProfileError(f"{path}: cannot read setpoint table: {exc}") from None
        if not rows:
            raise ProfileError(f"{path}: empty setpoint table")
        header = [h.strip() for h in rows[0]]
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise ProfileError(f"{path}: missing columns {', '.join(missing)}")
        data = []
        for lineno, row in enumerate(rows[1:], start=2):
            if not row:  # a blank line (an editor's trailing newline) carries no cycle
                continue
            if len(row) != len(header):
                raise ProfileError(f"{path}: line {lineno}: {len(row)} fields, header has {len(header)}")
            try:
                vals = [float(x) for x in row]
            except ValueError:
                col, text = next((h, x) for h, x in zip(header, row) if not _is_float(x))
                raise ProfileError(f"{path}: line {lineno}: column {col}: {text!r} is not a number") from None
            if not all(math.isfinite(v) for v in vals):
                col = next(h for h, v in zip(header, vals) if not math.isfinite(v))
                raise ProfileError(f"{path}: line {lineno}: column {col}: NaN or infinite value")
            data.append(vals)
        if len(data) < 2:
            raise ProfileError(f"{path}: fewer than two rows")
        arr = np.asarray(data)
        cols = {h: arr[:, i] for i, h in enumerate(header)}
        t = cols["time_s"]
        dt = np.diff(t)
        if np.any(dt <= 0):
            raise ProfileError(f"{path}: time_s must increase (line {int(np.argmax(dt <= 0)) + 3})")
        return cls(cols, float(np.median(dt)), dict(meta or {}))


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
