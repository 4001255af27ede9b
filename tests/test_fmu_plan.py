"""Fig. 15 in CI: the FMU driven by a planned profile's setpoints tracks the plan, and with the
random field off its forces agree with the planner's inverse dynamics (Eq. 10). Bands: docs/fmu.md."""

from __future__ import annotations

import numpy as np
import pytest

from fmu.plant import GEOMETRY_FAULT, ShovelPlant
from hil.rig import load_rig
from planner.plan import plan_dig
from planner.sample_pile import pile_height

SPEED_RMSE_MAX = 0.05        # of the planned peak motor speed
HOIST_FORCE_RMSE_MAX = 0.10  # of the planned peak hoist force
CROWD_FORCE_RMSE_MAX = 0.15  # of the planned peak |crowd force| (small, and it crosses zero)
VOLUME_ERROR_MAX = 0.15      # relative, final loaded volume

NAMES = ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N", "volume_m3", "status_word")


@pytest.fixture(scope="module")
def plan():
    rig = load_rig()
    # the bundled sample pile's height field on a grid around the dig plane, fitted by the PRS (Eq. 1-5)
    x, y = np.meshgrid(np.linspace(-1.0, 3.0, 41), np.linspace(1.0, 5.0, 81))
    pts = np.column_stack([x.ravel(), y.ravel(), pile_height(x.ravel(), y.ravel())])
    return plan_dig(pts, rig, check=False)  # fitted, the toe found in the points


def run_plan(fmu_path, plan, **parameters):
    prof = plan.profile
    with ShovelPlant(fmu_path, plan.rig, surface=plan.surface, start_yz_m=plan.start_yz_m,
                     step_s=prof.cycle_s, parameters=parameters) as plant:
        out = plant.run(prof["hoist_setpoint_mA"], prof["crowd_setpoint_mA"], names=NAMES)
    # row i of the outputs is the state at t_{i+1}: compare with the plan's row i+1
    return {k: v[:-1] for k, v in out.items()}, {k: prof[k][1:] for k in prof.columns}


def rel_rmse(actual, planned):
    return float(np.sqrt(np.mean((actual - planned) ** 2)) / np.abs(planned).max())


def test_fmu_tracks_the_planned_speeds_and_forces(fmu_path, plan):
    act, ref = run_plan(fmu_path, plan)
    assert not np.any(act["status_word"] & GEOMETRY_FAULT)
    for name in ("hoist_speed_rpm", "crowd_speed_rpm"):
        assert np.abs(ref[name]).max() > 300.0  # a real dig, not a standstill
        assert rel_rmse(act[name], ref[name]) < SPEED_RMSE_MAX, name
    assert rel_rmse(act["hoist_force_N"], ref["hoist_force_N"]) < HOIST_FORCE_RMSE_MAX
    assert rel_rmse(act["crowd_force_N"], ref["crowd_force_N"]) < CROWD_FORCE_RMSE_MAX
    assert act["volume_m3"][-1] == pytest.approx(plan.V_m3, rel=VOLUME_ERROR_MAX)


def test_random_field_opens_a_gap_like_fig_15(fmu_path, plan):
    plain, ref = run_plan(fmu_path, plan)
    field, _ = run_plan(fmu_path, plan, resistance_field_enabled=True, resistance_field_amplitude=0.3)
    gap_plain = rel_rmse(plain["hoist_force_N"], ref["hoist_force_N"])
    gap_field = rel_rmse(field["hoist_force_N"], ref["hoist_force_N"])
    assert gap_field > gap_plain
    # the speed loops still hold the plan: the gap shows in the forces, as in Figs. 14 and 15
    assert rel_rmse(field["hoist_speed_rpm"], ref["hoist_speed_rpm"]) < SPEED_RMSE_MAX
