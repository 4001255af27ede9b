"""Geometry of the working device (Table 1 placed in the rig frame; see docs/geometry.md).

Frame: y forward, z up, ground z = 0 at the slew axis. The boom foot sits at
(boom_foot_y_m, H - L_m1*sin(alpha_b)); the crowd (shipper) shaft O is L_m1 along the boom, at
height H; the boom-point sheave centre B is L_m2 further along the boom. The handle and the
dipper are collinear rods on one axis through O (the model Eq. 10 encodes): the handle runs from
r - L_h to r, the dipper from the handle end E (at r) to the teeth D (at r + L_d). theta is the
angle of that axis from the downward vertical, so e_r = (sin theta, -cos theta) and
e_theta = (cos theta, sin theta).

The rope comes up along the boom, wraps over the top and front of the sheave (clockwise seen with
y to the right) and leaves it at the tangent point T towards E.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.params import Structure


@dataclass(frozen=True)
class Geometry:
    """Fixed points and lengths of the working device, in m, kg and rad."""

    foot_y_m: float
    foot_z_m: float
    O_y_m: float
    O_z_m: float
    B_y_m: float
    B_z_m: float
    boom_angle_rad: float
    sheave_radius_m: float
    L_h_m: float
    L_d_m: float
    m_h_kg: float
    m_0_kg: float
    gravity_m_s2: float
    dipper_bottom_offset_m: float

    @classmethod
    def from_structure(cls, s: Structure) -> Geometry:
        a = math.radians(s.boom_angle_deg)
        foot_y, foot_z = s.boom_foot_y_m, s.H_m - s.L_m1_m * math.sin(a)
        O_y, O_z = foot_y + s.L_m1_m * math.cos(a), s.H_m
        B_y, B_z = O_y + s.L_m2_m * math.cos(a), O_z + s.L_m2_m * math.sin(a)
        return cls(foot_y, foot_z, O_y, O_z, B_y, B_z, a, s.sheave_radius_m, s.L_h_m, s.L_d_m,
                   s.m_h_kg, s.m_0_kg, s.gravity_m_s2, s.dipper_bottom_offset_m)

    @property
    def O(self) -> tuple[float, float]:  # noqa: E743 (the paper names the crowd shaft O)
        return (self.O_y_m, self.O_z_m)

    @property
    def B(self) -> tuple[float, float]:
        return (self.B_y_m, self.B_z_m)

    @property
    def rope_entry_angle_rad(self) -> float:
        """Polar angle (about B, from +y) where the rope coming up along the boom meets the sheave:
        the top of the sheave, on the boom's upper normal."""
        return self.boom_angle_rad + math.pi / 2


def teeth_from_joint(r_m, theta_rad, geo: Geometry):
    """Forward kinematics: handle extension r and angle theta -> teeth position (y, z), m.

    D = O + (r + L_d) * e_r with e_r = (sin theta, -cos theta)."""
    R = np.asarray(r_m, dtype=float) + geo.L_d_m
    th = np.asarray(theta_rad, dtype=float)
    return geo.O_y_m + R * np.sin(th), geo.O_z_m - R * np.cos(th)


def handle_end_from_joint(r_m, theta_rad, geo: Geometry):
    """The handle end E = O + r * e_r, where the rope pulls (m)."""
    r = np.asarray(r_m, dtype=float)
    th = np.asarray(theta_rad, dtype=float)
    return geo.O_y_m + r * np.sin(th), geo.O_z_m - r * np.cos(th)


def joint_from_teeth(y_m, z_m, geo: Geometry):
    """Inverse kinematics: teeth (y, z) -> (r, theta): R = |D - O|, r = R - L_d,
    theta = atan2(d_y, -d_z)."""
    dy = np.asarray(y_m, dtype=float) - geo.O_y_m
    dz = np.asarray(z_m, dtype=float) - geo.O_z_m
    return np.hypot(dy, dz) - geo.L_d_m, np.arctan2(dy, -dz)
