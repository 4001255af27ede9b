"""The shovel model against closed forms: geometry, kinematics, rope, Eq. 10, resistance, Eq. 11,
energy, drive limits, and the three path families."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.rig import load_rig
from planner.dynamics import eq10_forces, inverse_dynamics, simulate
from planner.export import allowed_force_N, crowd_speed_rpm, hoist_speed_rpm, speed_at_rated_m_s
from planner.geometry import Geometry, handle_end_from_joint, joint_from_teeth, teeth_from_joint
from planner.kinematics import JointMotion, RopeState, joint_motion, rope_state
from planner.objective import energies_J
from planner.resistance import Section, loaded_volume_m3, resistance_N
from planner.surface import Surface
from planner.trajectory import ls_path, ptp_path, tvp_path

RIG = load_rig()
GEO = Geometry.from_structure(RIG.structure)
FREE_AIR = RIG.material.model_copy(update={"K1_Pa": 0.0, "density_kg_m3": 0.0})


def flat_surface(height_m: float) -> Surface:
    beta = np.zeros((2, 2))
    beta[0, 0] = height_m
    return Surface(beta, 0.0, 1.0, 0.0, 1.0)


def dig_path(n=4001, T=12.0):
    """A PTP path from near the toe up and out through the working range."""
    return ptp_path([-3.0, 2.0, 1.5, 1.6, T], (1.9, 0.05), n)


def test_frame_places_O_and_the_sheave_as_the_notes_do():
    assert GEO.O_y_m == pytest.approx(1.135, abs=1e-3)
    assert GEO.O_z_m == pytest.approx(1.450, abs=1e-3)
    assert GEO.B_y_m == pytest.approx(2.642, abs=1e-3)
    assert GEO.B_z_m == pytest.approx(2.956, abs=1e-3)
    # the boom foot, O and B are on one line at the boom angle
    assert math.degrees(math.atan2(GEO.B_z_m - GEO.foot_z_m, GEO.B_y_m - GEO.foot_y_m)) == pytest.approx(45.0)


def test_kinematics_round_trip():
    y, z = np.meshgrid(np.linspace(1.5, 3.6, 15), np.linspace(0.0, 2.0, 11))
    r, th = joint_from_teeth(y, z, GEO)
    y2, z2 = teeth_from_joint(r, th, GEO)
    np.testing.assert_allclose(y2, y, atol=1e-12)
    np.testing.assert_allclose(z2, z, atol=1e-12)
    # teeth sit L_d beyond the handle end on the handle axis
    Ey, Ez = handle_end_from_joint(r, th, GEO)
    np.testing.assert_allclose(np.hypot(y - Ey, z - Ez), GEO.L_d_m, atol=1e-12)
    # theta from the downward vertical: straight below O is theta = 0
    assert float(joint_from_teeth(GEO.O_y_m, 0.0, GEO)[1]) == pytest.approx(0.0)


def test_joint_rates_equal_finite_differences_of_r_and_theta():
    p = dig_path()
    j = joint_motion(p.y_m, p.z_m, p.vy_m_s, p.vz_m_s, p.ay_m_s2, p.az_m_s2, GEO)
    t = p.t_s
    inner = slice(5, -5)
    np.testing.assert_allclose(np.gradient(j.r_m, t)[inner], j.r_dot_m_s[inner], atol=2e-6)
    np.testing.assert_allclose(np.gradient(j.theta_rad, t)[inner], j.theta_dot_rad_s[inner], atol=2e-6)
    np.testing.assert_allclose(np.gradient(j.r_dot_m_s, t)[inner], j.r_ddot_m_s2[inner], atol=2e-6)
    np.testing.assert_allclose(np.gradient(j.theta_dot_rad_s, t)[inner], j.theta_ddot_rad_s2[inner], atol=2e-6)


def test_rope_speed_is_minus_the_rate_of_rope_length():
    p = dig_path()
    j = joint_motion(p.y_m, p.z_m, p.vy_m_s, p.vz_m_s, p.ay_m_s2, p.az_m_s2, GEO)
    rope = rope_state(j.r_m, j.theta_rad, j.r_dot_m_s, j.theta_dot_rad_s, GEO)
    dL = np.gradient(rope.length_m, p.t_s)
    inner = slice(5, -5)
    np.testing.assert_allclose(-dL[inner], rope.speed_m_s[inner], atol=2e-6)
    assert np.max(np.abs(rope.speed_m_s)) > 0.05  # the check is not vacuous
    np.testing.assert_allclose(rope.cos_varpi ** 2 + rope.sin_varpi ** 2, 1.0, atol=1e-12)


def test_static_pose_balances_gravity():
    """At rest and in free air, the rope's moment about O and the crowd force balance the weight
    of handle and dipper (torques and forces computed independently of Eq. 10)."""
    y, z = np.array([2.0, 2.6, 3.2]), np.array([0.2, 0.9, 1.6])
    zero = np.zeros(3)
    r, th = joint_from_teeth(y, z, GEO)
    joint = JointMotion(r, th, zero, zero, zero, zero)
    rope = rope_state(r, th, zero, zero, GEO)
    F_h, F_c, slack, singular = eq10_forces(joint, rope, zero, zero, GEO.m_0_kg, GEO)
    assert not slack.any() and not singular.any()
    g, mh, md = GEO.gravity_m_s2, GEO.m_h_kg, GEO.m_0_kg
    e_r = np.stack([np.sin(th), -np.cos(th)])
    e_th = np.stack([np.cos(th), np.sin(th)])
    u = -rope.cos_varpi * e_r + rope.sin_varpi * e_th  # unit vector along the rope, E -> sheave
    # torque about O (y-z plane, counter-clockwise positive): rope at E, weights at the rod centres
    torque_rope = r * (e_r[0] * u[1] - e_r[1] * u[0]) * F_h
    arm_h, arm_d = r - GEO.L_h_m / 2, r + GEO.L_d_m / 2
    torque_gravity = -g * (mh * arm_h + md * arm_d) * e_r[0]
    np.testing.assert_allclose(torque_rope + torque_gravity, 0.0, atol=1e-6 * np.max(np.abs(torque_rope)))
    # along the handle: crowd force + rope + weight
    axial = F_c + F_h * (u[0] * e_r[0] + u[1] * e_r[1]) - (mh + md) * g * e_r[1]
    np.testing.assert_allclose(axial, 0.0, atol=1e-6 * np.max(np.abs(F_h)))


def _potential_J(state, m_d):
    j = state.joint
    zc = -np.cos(j.theta_rad) * (GEO.m_h_kg * (j.r_m - GEO.L_h_m / 2) + m_d * (j.r_m + GEO.L_d_m / 2))
    return GEO.gravity_m_s2 * zc


def test_energy_of_the_drives_equals_the_rise_in_potential_energy_in_free_air():
    """Rest to rest, E_h + E_c = int F_h v_r + F_c r_dot dt = delta of potential energy."""
    p = dig_path(n=20001)
    st = simulate(p.t_s, p.y_m, p.z_m, p.vy_m_s, p.vz_m_s, p.ay_m_s2, p.az_m_s2, GEO, None, FREE_AIR)
    E_h, E_c = energies_J(st)
    pot = _potential_J(st, GEO.m_0_kg)
    assert E_h + E_c == pytest.approx(pot[-1] - pot[0], rel=1e-4)
    assert abs(E_c) > 100  # both drives do work
    # and the energy rate equals the rate of (kinetic + potential) energy at every instant
    j = st.joint
    inertia = (GEO.m_h_kg * (j.r_m ** 2 - GEO.L_h_m * j.r_m + GEO.L_h_m ** 2 / 3)
               + GEO.m_0_kg * (j.r_m ** 2 + GEO.L_d_m * j.r_m + GEO.L_d_m ** 2 / 3))
    kin = 0.5 * (GEO.m_h_kg + GEO.m_0_kg) * j.r_dot_m_s ** 2 + 0.5 * inertia * j.theta_dot_rad_s ** 2
    power = st.hoist_power_W + st.crowd_power_W
    np.testing.assert_allclose(power[5:-5], np.gradient(kin + pot, p.t_s)[5:-5], atol=1e-3 * np.max(np.abs(power)))


def test_energy_with_resistance_adds_the_work_against_the_pile():
    mat = RIG.material.model_copy(update={"density_kg_m3": 0.0})  # constant dipper mass
    surf = flat_surface(0.6)
    sec = Section.of(surf, 1.0)
    p = dig_path(n=20001)
    st = simulate(p.t_s, p.y_m, p.z_m, p.vy_m_s, p.vz_m_s, p.ay_m_s2, p.az_m_s2, GEO, sec, mat)
    E_h, E_c = energies_J(st)
    pot = _potential_J(st, GEO.m_0_kg)
    j = st.joint
    W_res = np.trapezoid(st.F_t_N * (GEO.L_d_m + j.r_m) * j.theta_dot_rad_s + st.F_n_N * j.r_dot_m_s, p.t_s)
    assert W_res > 500
    assert E_h + E_c == pytest.approx(pot[-1] - pot[0] + W_res, rel=1e-4)


def test_volume_of_a_level_cut_through_a_flat_pile_is_width_times_depth_times_length():
    t = np.linspace(0, 10, 2001)
    y = 2.0 + 0.1 * t  # 1 m forward at constant speed, 0.25 m under a flat top
    depth = np.full_like(t, 0.25)
    V = loaded_volume_m3(t, depth, np.full_like(t, 0.1), 0.66)
    assert V[0] == 0.0
    assert V[-1] == pytest.approx(0.66 * 0.25 * 1.0, rel=1e-12)
    # retreating takes nothing in
    assert loaded_volume_m3(t, depth, np.full_like(t, -0.1), 0.66)[-1] == 0.0
    sec = Section.of(flat_surface(0.25), 1.0)
    st = simulate(t, y, np.zeros_like(t), np.full_like(t, 0.1), np.zeros_like(t), np.zeros_like(t),
                  np.zeros_like(t), GEO, sec, RIG.material)
    assert st.volume_m3[-1] == pytest.approx(0.66 * 0.25, rel=1e-9)


def test_resistance_is_specific_cutting_resistance_and_vanishes_at_rest():
    F_t, F_n = resistance_N(np.array([0.3, 0.3, 0.0]), np.array([1.0, 0.0, 1.0]), RIG.material)
    assert F_t[0] == pytest.approx(RIG.material.K1_Pa * RIG.material.dipper_width_m * 0.3, rel=1e-6)
    assert F_t[1] == 0.0 and F_t[2] == 0.0
    assert F_n[0] == pytest.approx(RIG.material.psi * F_t[0])


def test_slack_rope_and_rope_along_the_handle_are_flagged_not_divided_through():
    n = 3
    r = np.full(n, 1.5)
    th = np.full(n, 0.6)
    zero = np.zeros(n)
    # the dipper falling fast: theta_ddot strongly negative needs a pushing rope
    joint = JointMotion(r, th, zero, zero, zero, np.array([0.0, -5.0, 0.0]))
    rope = RopeState(zero, zero, np.array([0.5, 0.5, 1.0]), np.array([math.sqrt(0.75), math.sqrt(0.75), 0.0]))
    F_h, F_c, slack, singular = eq10_forces(joint, rope, zero, zero, GEO.m_0_kg, GEO)
    assert list(slack) == [False, True, False]
    assert list(singular) == [False, False, True]
    assert np.all(np.isfinite(F_h)) and np.all(np.isfinite(F_c))


def test_inverse_dynamics_from_positions_agrees_with_the_closed_form_derivatives():
    p = dig_path(n=2001)
    surf = flat_surface(0.5)
    exact, flags = inverse_dynamics(p.t_s, p.y_m, p.z_m, surf, RIG, teeth_vy_m_s=p.vy_m_s,
                                    teeth_vz_m_s=p.vz_m_s, teeth_ay_m_s2=p.ay_m_s2, teeth_az_m_s2=p.az_m_s2)
    fd, _ = inverse_dynamics(p.t_s, p.y_m, p.z_m, surf, RIG)
    for name in ("hoist_force_N", "crowd_force_N"):
        scale = np.max(np.abs(exact[name]))
        np.testing.assert_allclose(fd[name][2:-2], exact[name][2:-2], atol=2e-3 * scale)
    assert set(flags) == {"slack_rope", "singular"}
    assert exact["volume_m3"][-1] > 0


def test_drive_force_limits_match_table_2_within_one_percent():
    assert allowed_force_N(RIG.drives.hoist) == pytest.approx(RIG.limits.F_ha_N, rel=0.01)
    assert allowed_force_N(RIG.drives.crowd) == pytest.approx(RIG.limits.F_ca_N, rel=0.01)
    assert allowed_force_N(RIG.drives.hoist) == pytest.approx(38850, rel=0.002)
    assert speed_at_rated_m_s(RIG.drives.hoist) == pytest.approx(0.255, abs=0.001)
    assert speed_at_rated_m_s(RIG.drives.crowd) == pytest.approx(0.198, abs=0.001)


def test_motor_speeds_follow_gear_drum_and_the_crowd_theta_coupling():
    h = RIG.drives.hoist
    assert float(hoist_speed_rpm(speed_at_rated_m_s(h), h)) == pytest.approx(h.rated_speed_rpm)
    c = RIG.drives.crowd
    base = float(crowd_speed_rpm(0.1, 0.0, c))
    assert base == pytest.approx(c.gear_ratio * 0.1 / c.radius_m * 60 / (2 * math.pi))
    # rack under the handle (theta_coupling = +1): raising the handle turns the pinion forward
    with_theta = float(crowd_speed_rpm(0.1, 0.05, c))
    assert with_theta - base == pytest.approx(c.gear_ratio * 0.05 * 60 / (2 * math.pi))
    none = c.model_copy(update={"theta_coupling": 0.0})
    assert float(crowd_speed_rpm(0.1, 0.05, none)) == pytest.approx(base)


def test_ptp_path_rests_at_both_ends_and_reaches_its_end_displacement():
    x = [-4.0, 3.0, 1.7, 1.8, 13.0]
    p = ptp_path(x, (1.9, 0.0), 1001)
    assert p.t_s[-1] == pytest.approx(13.0)
    assert p.y_m[-1] - p.y_m[0] == pytest.approx(1.7) and p.z_m[-1] - p.z_m[0] == pytest.approx(1.8)
    for a in (p.vy_m_s, p.vz_m_s, p.ay_m_s2, p.az_m_s2):
        assert abs(a[0]) < 1e-12 and abs(a[-1]) < 1e-12
    # the degree-6 term in normalised time: its largest effect is c6/64 at mid-stroke
    base = ptp_path([0.0, 0.0, 1.7, 1.8, 13.0], (1.9, 0.0), 1001)
    assert np.max(p.y_m - base.y_m) == pytest.approx(4.0 / 64, rel=1e-6)
    assert np.max(base.z_m - p.z_m) == pytest.approx(3.0 / 64, rel=1e-6)
    np.testing.assert_allclose(np.gradient(p.y_m, p.t_s)[3:-3], p.vy_m_s[3:-3], atol=1e-5)
    np.testing.assert_allclose(np.gradient(p.vz_m_s, p.t_s)[3:-3], p.az_m_s2[3:-3], atol=1e-5)


def test_tvp_path_is_a_trapezoid_that_reaches_its_displacement():
    x = [0.2, 0.7, 1.5, 0.3, 0.8, 1.7, 12.0]
    p = tvp_path(x, (1.9, 0.0), 12001)
    assert p.y_m[-1] - 1.9 == pytest.approx(1.5, abs=1e-6)
    assert p.z_m[-1] == pytest.approx(1.7, abs=1e-6)
    assert p.vy_m_s[0] == 0 and abs(p.vy_m_s[-1]) < 1e-9
    vu = 2 * 1.5 / (12.0 + 0.7 * 12 - 0.2 * 12)
    assert np.max(p.vy_m_s) == pytest.approx(vu, rel=1e-9)
    np.testing.assert_allclose(np.gradient(p.y_m, p.t_s)[3:-3], p.vy_m_s[3:-3], atol=1e-3)


def test_ls_path_keeps_a_constant_cutting_angle_and_starts_at_the_start_pose():
    delta = math.radians(70)
    p = ls_path([1.0, 1.2, delta, 10.0], (1.9, 0.0), 2001, GEO.O)
    assert p.y_m[0] == pytest.approx(1.9) and p.z_m[0] == pytest.approx(0.0, abs=1e-12)
    d = np.array([GEO.O_y_m - 1.9, GEO.O_z_m])
    pole = np.array([1.9, 0.0]) + 1.0 * d / np.linalg.norm(d)
    rad = np.stack([p.y_m - pole[0], p.z_m - pole[1]])
    vel = np.stack([p.vy_m_s, p.vz_m_s])
    speed = np.linalg.norm(vel, axis=0)
    ok = speed > 1e-6
    cosang = np.sum(rad * vel, axis=0)[ok] / (np.linalg.norm(rad, axis=0)[ok] * speed[ok])
    np.testing.assert_allclose(np.degrees(np.arccos(cosang)), 70.0, atol=1e-6)
    assert abs(p.vy_m_s[-1]) < 1e-12 and abs(p.ay_m_s2[0]) < 1e-12
