"""Kinematics: teeth motion -> joint motion (r, theta) and the hoist rope (length, speed, angle).

Arrays in, arrays out (numpy, one element per time sample). See docs/geometry.md for the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.geometry import Geometry

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class JointMotion:
    """Handle extension r (m), angle theta (rad) and their first and second time derivatives."""

    r_m: np.ndarray
    theta_rad: np.ndarray
    r_dot_m_s: np.ndarray
    theta_dot_rad_s: np.ndarray
    r_ddot_m_s2: np.ndarray
    theta_ddot_rad_s2: np.ndarray


@dataclass(frozen=True)
class RopeState:
    """Rope over the sheave: length from the sheave's entry point to E (m), speed reeling in
    positive (m/s), and the rope-handle angle varpi as cos/sin (Eq. 10)."""

    length_m: np.ndarray
    speed_m_s: np.ndarray
    cos_varpi: np.ndarray
    sin_varpi: np.ndarray


def joint_motion(y_m, z_m, vy_m_s, vz_m_s, ay_m_s2, az_m_s2, geo: Geometry) -> JointMotion:
    """Teeth position, velocity, acceleration -> r, theta and derivatives (inverse kinematics).

    With d = D - O, R = |d| = r + L_d, theta = atan2(d_y, -d_z):
    r_dot = v.e_r, theta_dot = v.e_theta / R, r_ddot = a.e_r + R theta_dot^2,
    theta_ddot = (a.e_theta - 2 r_dot theta_dot) / R.
    """
    dy = y_m - geo.O_y_m
    dz = z_m - geo.O_z_m
    R = np.hypot(dy, dz)
    s = dy / R  # sin theta
    c = -dz / R  # cos theta
    theta = np.arctan2(dy, -dz)
    r_dot = vy_m_s * s - vz_m_s * c  # v . e_r, e_r = (s, -c)
    w = (vy_m_s * c + vz_m_s * s) / R  # v . e_theta / R, e_theta = (c, s)
    r_ddot = ay_m_s2 * s - az_m_s2 * c + R * w * w
    th_ddot = (ay_m_s2 * c + az_m_s2 * s - 2.0 * r_dot * w) / R
    return JointMotion(R - geo.L_d_m, theta, r_dot, w, r_ddot, th_ddot)


def rope_state(r_m, theta_rad, r_dot_m_s, theta_dot_rad_s, geo: Geometry, *,
               with_length: bool = True) -> RopeState:
    """Rope from the sheave (centre B, radius r_h) to the handle end E = O + r e_r.

    Free length l = sqrt(rho^2 - r_h^2) (rho = |E - B|) plus the arc wrapped from the boom-side
    entry point to the tangent point T. With d = E - B and d_perp = d turned +90 degrees,
    T - B = r_h (r_h d + l d_perp) / rho^2 (the rope leaves the front of the sheave), and u, the
    unit vector from E to T, is (T - B - d) / l. The rope speed (reeling in positive) is
    v_r = u.E_dot = r sin(varpi) theta_dot - cos(varpi) r_dot with sin(varpi) = u.e_theta and
    cos(varpi) = -u.e_r, exactly the generalised rope forces of Eq. 10. with_length=False skips
    the length (the optimiser does not need it).
    """
    s = np.sin(theta_rad)
    c = np.cos(theta_rad)
    dy = geo.O_y_m + r_m * s - geo.B_y_m
    dz = geo.O_z_m - r_m * c - geo.B_z_m
    rho2 = dy * dy + dz * dz
    rh = geo.sheave_radius_m
    free = np.sqrt(np.maximum(rho2 - rh * rh, 1e-24))
    k = rh / rho2
    ty = k * (rh * dy - free * dz)  # T - B
    tz = k * (rh * dz + free * dy)
    inv = 1.0 / free
    uy = (ty - dy) * inv
    uz = (tz - dz) * inv
    sin_w = uy * c + uz * s  # u . e_theta
    cos_w = uz * c - uy * s  # -u . e_r
    v_r = r_m * sin_w * theta_dot_rad_s - cos_w * r_dot_m_s
    if with_length:
        wrap = np.mod(geo.rope_entry_angle_rad - np.arctan2(tz, ty), TWO_PI)
        length = free + rh * wrap
    else:
        length = np.full_like(free, np.nan)
    return RopeState(length, v_r, cos_w, sin_w)
