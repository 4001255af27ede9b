"""The one scaling of the signal chain: motor rpm <-> analog current (mA) <-> PLC counts.

Used by the planner's export, every link, the emulated PLC and the FMU's parameters; nothing
else in the project converts these units. The reference is unipolar (C8/C9 keep rope and handle
speeds >= 0): 0 rpm at the range's zero (0 mA, or 4 mA for "4-20mA"), full scale at 20 mA.

Deadband: the paper reports that commands below 50 rpm do not move the motor ("threshold
protection in the program"), so the export sends 0 for them rather than a command the inverter
ignores. NAMUR NE43 applies only to 4-20 mA: a current below the fault band's low edge is a
wire break, above its high edge a short.
"""

from __future__ import annotations

import math

import numpy as np

from planner.errors import UserError
from planner.params import Signal

FULL_SCALE_mA = 20.0


class ScalingError(UserError, ValueError):
    """A value outside what the signal chain can carry (names the signal and the value)."""


def apply_deadband(speed_rpm, deadband_rpm: float):
    """Commands with |speed| below the deadband become 0 (the motor would not move anyway)."""
    s = np.asarray(speed_rpm, dtype=float)
    return np.where(np.abs(s) < deadband_rpm, 0.0, s)


def rpm_to_mA(speed_rpm, full_scale_rpm: float, signal: Signal, *, deadband: bool = True):
    """Speed command (rpm) -> analog reference (mA): deadband, clip to [0, full scale], scale.

    The result never leaves [zero_mA, 20 mA] and never commands more than full scale.
    """
    s = np.asarray(speed_rpm, dtype=float)
    if not np.all(np.isfinite(s)):
        raise ScalingError("speed command contains NaN or infinite values")
    if deadband:
        s = apply_deadband(s, signal.deadband_rpm)
    s = np.clip(s, 0.0, full_scale_rpm)
    z = signal.zero_mA
    return z + (FULL_SCALE_mA - z) * s / full_scale_rpm


def mA_to_rpm(current_mA, full_scale_rpm: float, signal: Signal):
    """Analog reference (mA) -> speed (rpm), as the inverter's two-point input scaling reads it.

    Currents below the range's zero read as 0 rpm, above 20 mA as full scale (clipped)."""
    c = np.asarray(current_mA, dtype=float)
    z = signal.zero_mA
    return np.clip((c - z) / (FULL_SCALE_mA - z), 0.0, 1.0) * full_scale_rpm


def mA_to_counts(current_mA, signal: Signal):
    """Analog-output counts of the PLC (S7 style: zero of the range -> 0, 20 mA -> full scale)."""
    c = np.asarray(current_mA, dtype=float)
    z = signal.zero_mA
    counts = np.rint((c - z) / (FULL_SCALE_mA - z) * signal.counts_full_scale)
    return np.clip(counts, 0, signal.counts_full_scale).astype(np.int64)


def counts_to_mA(counts, signal: Signal):
    z = signal.zero_mA
    n = np.asarray(counts, dtype=float)
    return z + (FULL_SCALE_mA - z) * n / signal.counts_full_scale


def mA_to_uA(current_mA):
    """mA -> integer microamps for a uint16 register (0..65535 uA covers 0..65.5 mA).

    A Python number gives an int (the per-cycle path of every link: no numpy overhead), an
    array gives an int64 array."""
    if isinstance(current_mA, (int, float)):
        c = float(current_mA)
        if not (math.isfinite(c) and 0.0 <= c <= 65.535):
            raise ScalingError(f"current {c!r} mA cannot be written as a uint16 register in uA")
        return round(c * 1000.0)  # round half to even, as np.rint
    c = np.asarray(current_mA, dtype=float)
    if not np.all(np.isfinite(c)) or np.any(c < 0) or np.any(c > 65.535):
        raise ScalingError(f"current {c!r} mA cannot be written as a uint16 register in uA")
    return np.rint(c * 1000.0).astype(np.int64)


def uA_to_mA(current_uA):
    return np.asarray(current_uA, dtype=float) / 1000.0


NE43_OK = "ok"
NE43_WIRE_BREAK = "wire_break"
NE43_SHORT = "short"
NE43_OUT_OF_RANGE = "out_of_range"  # between the valid and the fault band: held, flagged


def ne43_state(current_mA: float, signal: Signal) -> str:
    """NAMUR NE43 diagnosis of an input current (only meaningful for 4-20 mA; 0-20 mA is 'ok'
    whatever the current, since a broken wire there reads as zero speed)."""
    if signal.range != "4-20mA":
        return NE43_OK
    lo_fault, hi_fault = signal.ne43_fault_mA
    lo_ok, hi_ok = signal.ne43_valid_mA
    if current_mA < lo_fault:
        return NE43_WIRE_BREAK
    if current_mA > hi_fault:
        return NE43_SHORT
    if current_mA < lo_ok or current_mA > hi_ok:
        return NE43_OUT_OF_RANGE
    return NE43_OK


def full_scale_rpm(signal: Signal, drive: str) -> float:
    """Full-scale speed of 'hoist' or 'crowd'."""
    if drive == "hoist":
        return signal.hoist_full_scale_rpm
    if drive == "crowd":
        return signal.crowd_full_scale_rpm
    raise ScalingError(f"unknown drive {drive!r} (hoist or crowd)")
