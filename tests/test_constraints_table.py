"""The constraint table C1-C13: each quantity taken from the dig where Eq. 19-25 put it, each
limit from its Table 2 key, each one's direction (<= or >=) and its boundary counted as met."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil.rig import load_rig
from planner.constraints import (
    NAMES,
    SENSE,
    ConstraintSet,
    constraint_values,
    describe_violations,
    limits_and_scales,
)
from planner.dynamics import DigState
from planner.export import crowd_speed_rpm
from planner.kinematics import JointMotion, RopeState
from planner.resistance import Section

RIG = load_rig()
LIMITS, CROWD = RIG.limits, RIG.drives.crowd

# The direction a user reads in Table 2: which constraints are lower bounds
AT_LEAST = {"C1", "C2", "C4", "C8", "C9"}


def _dig() -> DigState:
    """Four samples whose first, second-to-last, last, smallest and largest values all differ."""
    a = np.asarray
    n = 4
    joint = JointMotion(r_m=a([1.0, 1.9, 1.4, 1.2]), theta_rad=np.zeros(n),
                        r_dot_m_s=a([0.02, 0.09, -0.03, 0.05]), theta_dot_rad_s=a([0.0, 0.1, -0.2, 0.05]),
                        r_ddot_m_s2=np.zeros(n), theta_ddot_rad_s2=np.zeros(n))
    rope = RopeState(length_m=np.ones(n), speed_m_s=a([0.05, 0.21, -0.04, 0.12]), cos_varpi=np.ones(n),
                     sin_varpi=np.zeros(n))
    return DigState(t_s=a([0.0, 1.0, 2.0, 3.0]), y_m=a([2.0, 2.5, 3.1, 3.6]), z_m=a([0.4, 0.3, 0.9, 1.7]),
                    vy_m_s=np.zeros(n), vz_m_s=np.zeros(n), joint=joint, rope=rope, depth_m=np.zeros(n),
                    F_t_N=np.zeros(n), F_n_N=np.zeros(n), volume_m3=a([0.0, 0.05, 0.12, 0.15]),
                    hoist_force_N=a([1000.0, -30000.0, 20000.0, 5000.0]),
                    crowd_force_N=a([-8000.0, 4000.0, 15000.0, 2000.0]),
                    slack_rope=np.zeros(n, bool), singular=np.zeros(n, bool))


def test_each_quantity_is_taken_from_the_dig_where_eq_19_to_25_put_it():
    st = _dig()
    sec = Section(np.array([1.0, 0.2]), 3.0, 2.0, 0.0)  # f_s(y) = 1 + 0.2 (y - 3) / 2
    v = dict(zip(NAMES, constraint_values(st, sec, 0.05, crowd=CROWD)))
    assert v["C1"] == pytest.approx(0.3 - 0.05)  # lowest dipper bottom above z = 0
    assert v["C2"] == pytest.approx(1.7 - (1.0 + 0.2 * 0.6 / 2))  # teeth above the pile at the end
    assert v["C3"] == 1.9
    assert v["C4"] == v["C5"] == 0.15  # the volume at the end, not the largest or second-to-last
    assert (v["C6"], v["C7"], v["C8"]) == (0.21, 0.09, -0.04)
    motor = crowd_speed_rpm(st.joint.r_dot_m_s, st.joint.theta_dot_rad_s, CROWD)
    assert v["C9"] == pytest.approx(motor.min()) and motor.argmin() == 2
    assert (v["C10"], v["C11"]) == (30000.0, 15000.0)  # magnitudes: a braking force counts
    assert v["C12"] == pytest.approx(30000.0 * 0.21)
    assert v["C13"] == pytest.approx(15000.0 * 0.03)
    # the crowd's magnitude too: a pull larger than the largest push counts
    pull = dataclasses.replace(st, crowd_force_N=np.array([-18000.0, 4000.0, 15000.0, 2000.0]))
    assert dict(zip(NAMES, constraint_values(pull, sec, 0.05, crowd=CROWD)))["C11"] == 18000.0


def test_c9_without_a_crowd_drive_is_the_handle_speed_and_c2_without_a_pile_the_teeth_height():
    v = dict(zip(NAMES, constraint_values(_dig(), None, 0.0)))
    assert v["C9"] == -0.03
    assert v["C2"] == 1.7
    assert v["C1"] == 0.3


def test_c1_is_measured_from_the_fitted_ground_line_not_from_z_0():
    st = _dig()
    # ground through (y 2.5, z 0.25) rising 0.5 per m: floor 0.0, 0.25, 0.55, 0.8 under the samples
    v = constraint_values(st, None, 0.02, ground=(2.5, 0.25, 0.5))[0]
    assert v == pytest.approx(min(0.4 - 0.0, 0.3 - 0.25, 0.9 - 0.55, 1.7 - 0.8) - 0.02)


def test_each_limit_comes_from_its_table_2_key_and_each_scale_from_its_unit():
    L = LIMITS
    lim, scale = limits_and_scales(L, CROWD)
    assert dict(zip(NAMES, lim)) == pytest.approx({
        "C1": 0.0, "C2": L.h_e_m, "C3": L.r_a_m, "C4": L.fill_min * L.V_n_m3, "C5": L.fill_max * L.V_n_m3,
        "C6": L.v_ra_m_s, "C7": L.v_ha_m_s, "C8": L.v_r_min_m_s, "C9": L.crowd_motor_min_rpm, "C10": L.F_ha_N,
        "C11": L.F_ca_N, "C12": L.P_ha_W, "C13": L.P_ca_W})
    c9 = CROWD.gear_ratio * L.v_ha_m_s / CROWD.radius_m * 60 / (2 * math.pi)  # no swing term
    assert dict(zip(NAMES, scale)) == pytest.approx({
        "C1": L.h_e_m, "C2": L.h_e_m, "C3": L.r_a_m, "C4": L.V_n_m3, "C5": L.V_n_m3, "C6": L.v_ra_m_s,
        "C7": L.v_ha_m_s, "C8": L.v_ra_m_s, "C9": c9, "C10": L.F_ha_N, "C11": L.F_ca_N, "C12": L.P_ha_W,
        "C13": L.P_ca_W})


@pytest.mark.parametrize(("h_e_m", "height_scale_m"), [(0.0, 0.1), (0.04, 0.04), (1.5, 1.5)])
def test_heights_are_scaled_by_the_margin_or_by_0_1_m_without_one(h_e_m, height_scale_m):
    _, scale = limits_and_scales(LIMITS.model_copy(update={"h_e_m": h_e_m}), CROWD)
    assert scale[0] == scale[1] == height_scale_m


def _at_limits() -> tuple[np.ndarray, np.ndarray]:
    lim, scale = limits_and_scales(LIMITS, CROWD)
    return lim, scale


@pytest.mark.parametrize("name", NAMES)
def test_each_constraint_is_met_at_its_limit_and_violated_just_past_it(name):
    lim, scale = _at_limits()
    i = NAMES.index(name)
    assert (SENSE[i] < 0) == (name in AT_LEAST)
    inside = lim - SENSE * 0.5 * scale  # every constraint met with a margin of half its scale
    assert ConstraintSet(inside, lim, scale).violated(0.0) == []
    at = inside.copy()
    at[i] = lim[i]
    assert ConstraintSet(at, lim, scale).violated(0.0) == []  # the boundary itself is allowed
    past = inside.copy()
    past[i] = lim[i] + (-0.02 if name in AT_LEAST else 0.02) * scale[i]  # 2 % of its scale the wrong way
    cs = ConstraintSet(past, lim, scale)
    assert cs.violated(0.0) == [name]
    assert cs.scaled[i] == pytest.approx(0.02)
    assert cs.violated(0.02 + 1e-9) == []  # within the optimiser's tolerance
    op = ">=" if name in AT_LEAST else "<="
    assert f"violates {op} " in cs.describe([name])


def test_a_nan_quantity_is_violated_never_met():
    lim, scale = _at_limits()
    vals = lim - SENSE * 0.5 * scale
    vals[3] = math.nan
    assert ConstraintSet(vals, lim, scale).violated(0.01) == ["C4"]


def test_the_message_names_each_violated_constraint_its_meaning_value_and_limit():
    cons = {n: (1.0, 2.0) for n in NAMES}
    cons["C4"] = (0.1234567, 0.128)
    cons["C7"] = (0.15, 0.11)
    text = describe_violations(cons, ["C4", "C7"])
    assert text == ("C4 (loaded volume V, at least fill_min * V_n (m^3)): 0.1235 violates >= 0.128; "
                    "C7 (largest handle speed r_dot,max (m/s)): 0.15 violates <= 0.11")
    lim, scale = _at_limits()
    cs = ConstraintSet(lim.copy(), lim, scale)
    assert cs.describe(["C3"]) == describe_violations(cs.as_dict(), ["C3"])
    assert cs.as_dict()["C3"] == (LIMITS.r_a_m, LIMITS.r_a_m)
