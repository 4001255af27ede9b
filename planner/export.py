"""Export of a plan: rope and handle speed -> motor rpm -> deadband -> 0-20 mA (or 4-20 mA) and
PLC analog-output counts, one row per PLC cycle (the setpoint table the PLC plays).

Hoist: the drum (radius r_d, gear ratio i_h) reels the rope in, omega_h = i_h * v_r / r_d.

Crowd: the pinion (radius r_p, gear ratio i_c) sits on the shipper shaft at O and drives a rack
on the handle's underside (the handle rides over the shaft). The rack's contact point lies at
O - r_p e_theta; as a point of the handle it moves along e_r at r_dot + r_p theta_dot, and the
pinion's pitch circle there moves along e_r at r_p omega_p. No slip gives

    omega_p = r_dot / r_p + theta_dot,   omega_c = i_c * (r_dot / r_p + c_theta * theta_dot),

c_theta = rig drives.crowd.theta_coupling = +1 for this layout (-1 with the rack on the top side,
0 to ignore the coupling as the paper does; it is about 3-5 % of the crowd speed).

The scaling to mA and counts is `planner.signal`, the project's one scaling module. The speed
reference is unipolar: commands are clipped to [0, rated speed] before scaling, so a setpoint
never leaves the signal range nor asks more than the motor's rated speed.
"""

from __future__ import annotations

import math

import numpy as np

from planner import signal as sig
from planner.params import Drive, Drives, Signal
from planner.profile import SetpointProfile

RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


def hoist_speed_rpm(rope_speed_m_s, drive: Drive):
    """Hoist motor speed (rpm) for a rope speed (m/s, reeling in positive)."""
    return drive.gear_ratio * np.asarray(rope_speed_m_s, dtype=float) / drive.radius_m * RAD_S_TO_RPM


def crowd_speed_rpm(handle_speed_m_s, theta_dot_rad_s, drive: Drive):
    """Crowd motor speed (rpm): i_c (r_dot / r_p + theta_coupling * theta_dot)."""
    r_dot = np.asarray(handle_speed_m_s, dtype=float)
    th_dot = np.asarray(theta_dot_rad_s, dtype=float)
    return drive.gear_ratio * (r_dot / drive.radius_m + drive.theta_coupling * th_dot) * RAD_S_TO_RPM


def allowed_force_N(drive: Drive) -> float:
    """Largest rope/handle force of a drive, F_a = overload * T_N * eta * i / r (matches Table 2's
    F_ha and F_ca within 1 % with the 150 % inverter overload)."""
    return drive.overload * drive.rated_torque_Nm * drive.efficiency * drive.gear_ratio / drive.radius_m


def speed_at_rated_m_s(drive: Drive) -> float:
    """Rope/handle speed at the motor's rated speed (m/s), ignoring the theta coupling."""
    return drive.rated_speed_rpm / RAD_S_TO_RPM * drive.radius_m / drive.gear_ratio


def command_rpm(speed_rpm, drive: Drive, full_scale_rpm: float):
    """The speed command actually sent: unipolar, at most rated speed and full scale."""
    return np.clip(np.asarray(speed_rpm, dtype=float), 0.0, min(drive.rated_speed_rpm, full_scale_rpm))


def setpoints_mA(hoist_rpm, crowd_rpm, drives: Drives, signal: Signal):
    """Motor speeds (rpm) -> (hoist mA, crowd mA): clip to [0, rated], deadband, scale."""
    out = []
    for rpm, drive, name in ((hoist_rpm, drives.hoist, "hoist"), (crowd_rpm, drives.crowd, "crowd")):
        fs = sig.full_scale_rpm(signal, name)
        out.append(sig.rpm_to_mA(command_rpm(rpm, drive, fs), fs, signal))
    return out[0], out[1]


def to_profile(series: dict, rig, meta: dict | None = None, *, counts: bool = True) -> SetpointProfile:
    """Sample a plan's series at the PLC cycle and scale it: the setpoint table.

    `series` holds t_s, hoist_speed_rpm, crowd_speed_rpm, hoist_force_N, crowd_force_N,
    rope_speed_m_s, handle_speed_m_s, teeth_y_m, teeth_z_m, volume_m3 on any time grid."""
    cycle = rig.plc.cycle_s
    t_src = np.asarray(series["t_s"], dtype=float)
    n = int(math.floor(t_src[-1] / cycle + 1e-9)) + 1
    t = np.arange(n) * cycle
    if t[-1] < t_src[-1] - 1e-9:
        t = np.append(t, t_src[-1])  # the last row is the end of the dig (speeds back at zero)

    def at(name):
        return np.interp(t, t_src, np.asarray(series[name], dtype=float))

    h_rpm, c_rpm = at("hoist_speed_rpm"), at("crowd_speed_rpm")
    h_mA, c_mA = setpoints_mA(h_rpm, c_rpm, rig.drives, rig.signal)
    cols = {
        "time_s": t,
        "hoist_setpoint_mA": h_mA,
        "crowd_setpoint_mA": c_mA,
        "hoist_speed_rpm": h_rpm,
        "crowd_speed_rpm": c_rpm,
        "hoist_force_N": at("hoist_force_N"),
        "crowd_force_N": at("crowd_force_N"),
        "rope_speed_m_s": at("rope_speed_m_s"),
        "handle_speed_m_s": at("handle_speed_m_s"),
        "teeth_y_m": at("teeth_y_m"),
        "teeth_z_m": at("teeth_z_m"),
        "volume_m3": at("volume_m3"),
    }
    if counts:
        cols["hoist_setpoint_counts"] = sig.mA_to_counts(h_mA, rig.signal).astype(float)
        cols["crowd_setpoint_counts"] = sig.mA_to_counts(c_mA, rig.signal).astype(float)
    return SetpointProfile(cols, cycle, dict(meta or {}))
