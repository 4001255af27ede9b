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


def rope_state(r_m, theta_rad, r_dot_m_s, theta_dot_rad_s, geo: Geometry) -> RopeState:
    """Rope from the sheave (centre B, radius r_h) to the handle end E = O + r e_r.

    Free length sqrt(rho^2 - r_h^2) plus the arc wrapped from the boom-side entry point to the
    tangent point T. u is the unit vector from E to T; the rope speed (reeling in positive) is
    v_r = u.E_dot = r sin(varpi) theta_dot - cos(varpi) r_dot with sin(varpi) = u.e_theta and
    cos(varpi) = -u.e_r, exactly the generalised rope forces of Eq. 10.
    """
    s = np.sin(theta_rad)
    c = np.cos(theta_rad)
    Ey = geo.O_y_m + r_m * s
    Ez = geo.O_z_m - r_m * c
    dy = Ey - geo.B_y_m
    dz = Ez - geo.B_z_m
    rho2 = dy * dy + dz * dz
    rh = geo.sheave_radius_m
    free = np.sqrt(np.maximum(rho2 - rh * rh, 0.0))
    rho = np.sqrt(rho2)
    phi_T = np.arctan2(dz, dy) + np.arccos(np.minimum(rh / rho, 1.0))
    Ty = geo.B_y_m + rh * np.cos(phi_T)
    Tz = geo.B_z_m + rh * np.sin(phi_T)
    wrap = np.mod(geo.rope_entry_angle_rad - phi_T, TWO_PI)
    inv = 1.0 / np.maximum(free, 1e-12)
    uy = (Ty - Ey) * inv
    uz = (Tz - Ez) * inv
    sin_w = uy * c + uz * s  # u . e_theta
    cos_w = -(uy * s - uz * c)  # -u . e_r
    v_r = r_m * sin_w * theta_dot_rad_s - cos_w * r_dot_m_s
    return RopeState(free + rh * wrap, v_r, cos_w, sin_w)
