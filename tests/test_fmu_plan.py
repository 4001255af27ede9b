"""Fig. 15 in CI: the FMU driven by a planned profile's setpoints (the bundled sample pile, PTP).

- The `ideal` plant set is the planner's model: it tracks the plan's speeds and reproduces the
  inverse dynamics' forces (Eq. 10) and the swept volume closely (the consistency check).
- The `machine` set has the machine's physics: it must disagree the way the paper's bench does
  (Sec. 6, Figs 14-15, Table 5): speeds still follow, the fill falls short of the plan by 3-10
  points, the forces differ. Bands and their reasons: docs/fmu.md, docs/deviations.md."""

from __future__ import annotations

import numpy as np
import pytest

from fmu.plant import GEOMETRY_FAULT, ShovelPlant
from hil.rig import parse_rig
from planner.cloud import load_sample_pile
from planner.plan import plan_dig

IDEAL = parse_rig('[plant]\nset = "ideal"\n')
MACHINE = parse_rig('[plant]\nset = "machine"\n')
PAPER = parse_rig('[bounds]\npreset = "paper"\n')
NAMES = ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N", "hoist_load_cell_N",
         "crowd_load_cell_N", "volume_m3", "fill_factor", "swept_volume_m3", "status_word")


@pytest.fixture(scope="module")
def plan():
    return plan_dig(load_sample_pile(), IDEAL, check=False)  # the default rig's plan


@pytest.fixture(scope="module")
def paper_plan():
    # the paper's setup (Table 3's box, one start), the dig the 3 % band was set on: the ideal plant
    # tracks the default rig's shorter, faster dig's crowd speed to 3.9 % (measured), outside it
    return plan_dig(load_sample_pile(), PAPER, check=False)


def run_plan(fmu_path, plan, rig, **parameters):
    prof = plan.profile
    with ShovelPlant(fmu_path, rig, surface=plan.surface, start_yz_m=plan.start_yz_m,
                     step_s=prof.cycle_s, parameters=parameters) as plant:
        out = plant.run(prof["hoist_setpoint_mA"], prof["crowd_setpoint_mA"], names=NAMES)
    # row i of the outputs is the state at t_{i+1}: compare with the plan's row i+1
    return {k: v[:-1] for k, v in out.items()}, {k: prof[k][1:] for k in prof.columns}


def rel_rmse(actual, planned):
    return float(np.sqrt(np.mean((actual - planned) ** 2)) / np.abs(planned).max())


def test_ideal_plant_reproduces_the_plan(fmu_path, paper_plan):
    plan = paper_plan
    act, ref = run_plan(fmu_path, plan, IDEAL)
    assert not np.any(act["status_word"] & GEOMETRY_FAULT)
    for name in ("hoist_speed_rpm", "crowd_speed_rpm"):
        assert np.abs(ref[name]).max() > 300.0  # a real dig, not a standstill
        assert rel_rmse(act[name], ref[name]) < 0.03, name
    assert rel_rmse(act["hoist_force_N"], ref["hoist_force_N"]) < 0.03
    assert rel_rmse(act["crowd_force_N"], ref["crowd_force_N"]) < 0.06  # small, crosses zero
    np.testing.assert_array_equal(act["hoist_force_N"], act["hoist_load_cell_N"])  # ideal load cells
    np.testing.assert_array_equal(act["volume_m3"], act["swept_volume_m3"])  # the planner's Eq. 11
    assert act["volume_m3"][-1] == pytest.approx(plan.V_m3, rel=0.05)


def test_machine_plant_falls_short_of_the_plan_like_the_paper(fmu_path, plan):
    ideal, ref = run_plan(fmu_path, plan, IDEAL)
    act, _ = run_plan(fmu_path, plan, MACHINE)
    assert not np.any(act["status_word"] & GEOMETRY_FAULT)
    # Fig. 14: the speeds still "almost completely follow" (encoder steps and noise included)
    for name in ("hoist_speed_rpm", "crowd_speed_rpm"):
        assert rel_rmse(act[name], ref[name]) <= 0.05, name
    # Table 5 / Sec. 6: the paper plans 96.8 % and fills about 90 %: 3-10 points short
    shortfall = plan.fill_factor - act["fill_factor"][-1]
    assert 0.03 <= shortfall <= 0.10
    assert act["swept_volume_m3"][-1] > act["volume_m3"][-1]  # material swept but not taken in
    # Fig. 15: the forces differ visibly, more than the ideal plant's, and the torque-based
    # estimate differs from the load cell (friction and the motors' inertia)
    for name in ("hoist_force_N", "crowd_force_N"):
        assert rel_rmse(act[name], ref[name]) > 2 * rel_rmse(ideal[name], ref[name]), name
    assert rel_rmse(act["hoist_force_N"], act["hoist_load_cell_N"]) > 0.01


def test_random_field_opens_a_gap_like_fig_15(fmu_path, plan):
    plain, ref = run_plan(fmu_path, plan, IDEAL)
    field, _ = run_plan(fmu_path, plan, IDEAL, resistance_field_enabled=True, resistance_field_amplitude=0.3)
    gap_plain = rel_rmse(plain["hoist_force_N"], ref["hoist_force_N"])
    gap_field = rel_rmse(field["hoist_force_N"], ref["hoist_force_N"])
    assert gap_field > gap_plain
    # the speed loops still hold the plan: the gap shows in the forces, as in Figs. 14 and 15
    assert rel_rmse(field["hoist_speed_rpm"], ref["hoist_speed_rpm"]) < 0.03
