"""Eq. 10 inverse dynamics of the working device, on a teeth trajectory over the pile.

Eq. 10 (Lagrange, generalised coordinates r and theta; two collinear uniform rods, handle and
dipper) is triangular, so no matrix is solved:

    I(r)  = m_h (r^2 - L_h r + L_h^2/3) + m_d (r^2 + L_d r + L_d^2/3)
    I'(r) = 2 M r - (m_h L_h - m_d L_d),  M = m_h + m_d
    G     = g sin(theta) [m_h (r - L_h/2) + m_d (r + L_d/2)]
    F_h   = [I theta_ddot + I' r_dot theta_dot + G + F_t (L_d + r)] / (r sin varpi)
    F_c   = M r_ddot - I'/2 theta_dot^2 - M g cos(theta) + F_n + F_h cos(varpi)

m_d = m_0 + rho V(t) (the loaded material, Eq. 11). The dm/dt terms (a few newtons) are neglected.
A slack rope (F_h < 0) and a rope nearly along the handle (|sin varpi| small) are flagged, not
divided through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.geometry import Geometry
from planner.kinematics import JointMotion, RopeState, joint_motion, rope_state
from planner.params import Material
from planner.resistance import Section, cut_depth_m, loaded_volume_m3, resistance_N

SIN_VARPI_MIN = 1e-3  # below this the rope cannot turn the handle: flagged as singular


def eq10_forces(joint: JointMotion, rope: RopeState, F_t_N, F_n_N, m_d_kg, geo: Geometry):
    """Eq. 10 solved for (F_h, F_c, slack, singular); all arrays over time samples."""
    r = joint.r_m
    mh, Lh, Ld, g = geo.m_h_kg, geo.L_h_m, geo.L_d_m, geo.gravity_m_s2
    md = m_d_kg
    M = mh + md
    inertia = mh * (r * r - Lh * r + Lh * Lh / 3.0) + md * (r * r + Ld * r + Ld * Ld / 3.0)
    d_inertia = 2.0 * M * r - (mh * Lh - md * Ld)
    sin_th = np.sin(joint.theta_rad)
    cos_th = np.cos(joint.theta_rad)
    grav = g * sin_th * (mh * (r - 0.5 * Lh) + md * (r + 0.5 * Ld))
    moment = (inertia * joint.theta_ddot_rad_s2 + d_inertia * joint.r_dot_m_s * joint.theta_dot_rad_s
              + grav + F_t_N * (Ld + r))
    sw = rope.sin_varpi
    singular = np.abs(sw) < SIN_VARPI_MIN
    sw_safe = np.where(singular, np.copysign(SIN_VARPI_MIN, sw), sw)
    F_h = moment / (r * sw_safe)
    F_c = (M * joint.r_ddot_m_s2 - 0.5 * d_inertia * joint.theta_dot_rad_s ** 2 - M * g * cos_th
           + F_n_N + F_h * rope.cos_varpi)
    return F_h, F_c, F_h < 0.0, singular


@dataclass(frozen=True)
class DigState:
    """Everything the model says about one teeth trajectory, sample by sample (SI units)."""

    t_s: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    vy_m_s: np.ndarray
    vz_m_s: np.ndarray
    joint: JointMotion
    rope: RopeState
    depth_m: np.ndarray
    F_t_N: np.ndarray
    F_n_N: np.ndarray
    volume_m3: np.ndarray
    hoist_force_N: np.ndarray
    crowd_force_N: np.ndarray
    slack_rope: np.ndarray
    singular: np.ndarray

    @property
    def hoist_power_W(self) -> np.ndarray:
        return self.hoist_force_N * self.rope.speed_m_s

    @property
    def crowd_power_W(self) -> np.ndarray:
        return self.crowd_force_N * self.joint.r_dot_m_s


def simulate(t_s, y_m, z_m, vy, vz, ay, az, geo: Geometry, section: Section | None,
             material: Material, *, rope_length: bool = True) -> DigState:
    """Kinematics, rope, resistance, volume (Eq. 11) and Eq. 10 forces for a teeth trajectory.

    section None means digging in free air (no resistance, no load); rope_length=False leaves
    the rope length out (NaN), which the optimiser does not use."""
    joint = joint_motion(y_m, z_m, vy, vz, ay, az, geo)
    rope = rope_state(joint.r_m, joint.theta_rad, joint.r_dot_m_s, joint.theta_dot_rad_s, geo,
                      with_length=rope_length)
    if section is None:
        depth = np.zeros_like(y_m)
    else:
        depth = cut_depth_m(section, y_m, z_m)
    F_t, F_n = resistance_N(depth, np.hypot(vy, vz), material)
    V = loaded_volume_m3(t_s, depth, vy, material.dipper_width_m)
    m_d = geo.m_0_kg + material.density_kg_m3 * V
    F_h, F_c, slack, singular = eq10_forces(joint, rope, F_t, F_n, m_d, geo)
    return DigState(t_s, y_m, z_m, vy, vz, joint, rope, depth, F_t, F_n, V, F_h, F_c, slack,
                    singular)


def inverse_dynamics(t_s, teeth_y_m, teeth_z_m, surface, rig, *, teeth_vy_m_s=None,
                     teeth_vz_m_s=None, teeth_ay_m_s2=None, teeth_az_m_s2=None):
    """Hoist and crowd force (Eq. 10) for a teeth trajectory on a surface.

    Arrays in (time samples), arrays out. Velocities and accelerations not given are taken by
    second-order finite differences of the positions. `surface` is a `Surface` (its section at
    rig.dig.plane_x_m is dug) or None (free air).

    Returns (forces, flags): forces has hoist_force_N, crowd_force_N, tangential_resistance_N,
    normal_resistance_N, rope_speed_m_s, handle_speed_m_s, volume_m3; flags has slack_rope and
    singular (boolean arrays).
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(teeth_y_m, dtype=float)
    z = np.asarray(teeth_z_m, dtype=float)
    vy = np.gradient(y, t) if teeth_vy_m_s is None else np.asarray(teeth_vy_m_s, dtype=float)
    vz = np.gradient(z, t) if teeth_vz_m_s is None else np.asarray(teeth_vz_m_s, dtype=float)
    ay = np.gradient(vy, t) if teeth_ay_m_s2 is None else np.asarray(teeth_ay_m_s2, dtype=float)
    az = np.gradient(vz, t) if teeth_az_m_s2 is None else np.asarray(teeth_az_m_s2, dtype=float)
    geo = Geometry.from_structure(rig.structure)
    section = None if surface is None else Section.of(surface, rig.dig.plane_x_m)
    st = simulate(t, y, z, vy, vz, ay, az, geo, section, rig.material)
    forces = {
        "hoist_force_N": st.hoist_force_N,
        "crowd_force_N": st.crowd_force_N,
        "tangential_resistance_N": st.F_t_N,
        "normal_resistance_N": st.F_n_N,
        "rope_speed_m_s": st.rope.speed_m_s,
        "handle_speed_m_s": st.joint.r_dot_m_s,
        "volume_m3": st.volume_m3,
    }
    return forces, {"slack_rope": st.slack_rope, "singular": st.singular}
