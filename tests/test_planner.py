"""The dig planners end to end on analytic piles: PTP feasible and reported, infeasible digs named,
start pose at the toe, TVP/LS baselines, plan.json and the setpoint profile."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from hil.rig import RigError, load_rig, parse_rig
from planner.constraints import NAMES
from planner.plan import PlanError, fit_points, plan_dig, prepare_pile
from planner.profile import REQUIRED, SetpointProfile
from planner.start import StartPoseError
from planner.surface import Surface

# Table 3's t_f <= 16 s with v_ha = 0.11 m/s leaves the PTP family no feasible point on most piles
# (docs/deviations.md); this rig (the paper preset: Table 3's box, one start) widens t_f (and its
# Table 4 normalisation) so the paper's setup can be checked on these piles.
RIG_LONG = parse_rig('[bounds]\npreset = "paper"\nt_f_s = [8.0, 24.0]\n[objective]\nJ1_s = [8.0, 24.0]\n',
                     "long-dig rig")
RIG = load_rig()


def toe_of(surface: Surface, rig=RIG) -> tuple[float, float]:
    """The start pose the planner takes at the toe of a bare surface."""
    pile_ = prepare_pile(surface, rig)
    from planner.resistance import Section

    z = max(pile_.toe.z_m, float(Section.of(surface, rig.dig.plane_x_m).height_m(pile_.toe.y_m)))
    return pile_.toe.y_m, z


def pile(toe_y_m=2.4, face_deg=62.0, crest_m=1.5, k=6) -> Surface:
    """The surface the planner fits (order k) to a noise-free grid of a generated pile (level
    ground, no boulders) over the default crop box."""
    from planner.pile_gen import pile_height, pile_spec

    spec = pile_spec(0, toe_y_m=toe_y_m, face_deg=face_deg, crest_h_m=crest_m, pitch_deg=0.0,
                     roll_deg=0.0, ripple_m=0.0, boulders=(), top_slope=0.03)
    x, y = np.meshgrid(np.linspace(-2.0, 4.0, 61), np.linspace(1.2, 4.2, 151))
    z = pile_height(x, y, spec)
    return fit_points(np.column_stack([x.ravel(), y.ravel(), z.ravel()]), RIG, k).surface


@pytest.fixture(scope="module")
def ptp_plan():
    return plan_dig(pile(), RIG_LONG, "ptp")


def test_ptp_plan_is_feasible_and_fills_the_dipper(ptp_plan):
    p = ptp_plan
    assert p.feasible and p.violated == []
    assert 0.8 <= p.fill_factor <= 1.1
    assert p.fill_factor == pytest.approx(p.V_m3 / RIG_LONG.limits.V_n_m3)
    tol = RIG_LONG.optimizer.constraint_tolerance
    lim = RIG_LONG.limits
    c = p.constraints
    assert set(c) == set(NAMES)
    assert c["C6"][0] <= lim.v_ra_m_s * (1 + tol) and c["C7"][0] <= lim.v_ha_m_s * (1 + tol)
    assert c["C3"][0] <= lim.r_a_m * (1 + tol)
    assert c["C9"][0] >= -tol * lim.v_ha_m_s
    assert np.max(p.series["handle_speed_m_s"]) <= lim.v_ha_m_s * (1 + tol)
    assert np.max(np.abs(p.series["hoist_force_N"])) <= lim.F_ha_N
    # the objective is Eq. 17 of its parts (Table 4 normalisation, weights 0.4/0.3/0.3)
    J = (0.4 * (p.J1 - 8.0) / 16.0 + 0.3 * p.J2 / 2.0 + 0.3 * p.J3 / 0.03)
    assert p.J == pytest.approx(J, rel=1e-9)
    assert p.J2 == pytest.approx(abs(1 - p.fill_factor))
    assert p.J3 == pytest.approx((p.E_h_J + p.E_c_J) / 3.6e6 / p.V_m3, rel=1e-6)
    assert p.t_f_s == pytest.approx(p.J1)


def test_cobyla_budget_and_history(ptp_plan):
    p = ptp_plan
    assert 10 <= p.evaluations <= RIG_LONG.optimizer.max_evaluations
    assert len(p.history) == p.evaluations
    assert np.min(p.history[p.history_violation <= 0.01]) <= p.J + 1e-9
    assert p.solve_time_s > 0


def test_plan_starts_at_the_toe_and_reports_it(ptp_plan):
    p = ptp_plan
    toe = toe_of(pile(), RIG_LONG)
    assert p.start_yz_m == pytest.approx(toe)
    assert p.series["teeth_y_m"][0] == pytest.approx(toe[0]) and p.series["teeth_z_m"][0] == pytest.approx(toe[1])
    # on a bare surface the toe is the fitted section's: k = 6 rounds the foot of the generated
    # face (toe at 2.4 m) and puts it ~15 cm early (from the points it is found within 2 cm)
    assert 2.15 < toe[0] < 2.45 and -0.05 <= toe[1] < 0.15
    d = p.to_json_dict()
    assert d["start"]["source"] == "toe"


def test_plan_profile_and_json(ptp_plan, tmp_path):
    p = ptp_plan
    prof = p.profile
    for col in REQUIRED + ("rope_speed_m_s", "handle_speed_m_s", "teeth_y_m", "teeth_z_m", "volume_m3"):
        assert col in prof.columns
    dt = np.diff(prof.time_s)
    assert np.allclose(dt[:-1], RIG_LONG.plc.cycle_s) and 0 < dt[-1] <= RIG_LONG.plc.cycle_s + 1e-12
    assert prof.duration_s == pytest.approx(p.t_f_s)
    assert prof["volume_m3"][-1] == pytest.approx(p.V_m3, rel=1e-3)
    assert np.all((prof["hoist_setpoint_mA"] >= 0) & (prof["hoist_setpoint_mA"] <= 20))
    assert prof["hoist_setpoint_mA"].max() > 4  # a real command, not all deadband
    assert prof.meta["method"] == "ptp" and prof.meta["fill_factor"] == p.fill_factor
    d = json.loads(json.dumps(p.to_json_dict(), allow_nan=False))
    for key in ("method", "feasible", "J", "J1", "J2", "J3", "V_m3", "fill_factor", "t_f_s",
                "E_per_kWh_m3", "constraints", "evaluations", "solve_time_s"):
        assert key in d
    assert d["constraints"]["C7"]["limit"] == RIG_LONG.limits.v_ha_m_s
    assert d["surface_fit"] is None  # planned on a given surface
    for name in ("t_s", "teeth_y_m", "r_m", "theta_rad", "rope_length_m", "rope_speed_m_s",
                 "handle_speed_m_s", "theta_dot_rad_s", "hoist_force_N", "crowd_force_N",
                 "hoist_power_W", "crowd_power_W", "volume_m3", "hoist_speed_rpm", "crowd_speed_rpm"):
        assert len(p.series[name]) == len(p.series["t_s"])


def test_infeasible_dig_names_the_violated_constraints():
    low = pile(toe_y_m=2.9, face_deg=60.0, crest_m=0.3)  # a low heap far out: the dipper cannot fill
    with pytest.raises(PlanError) as exc:
        plan_dig(low, RIG, "ptp")
    msg = str(exc.value)
    assert "C4" in msg and "violates >=" in msg and "0.128" in msg
    assert re.search("face (is )?too low or too far", msg)  # the machine's terms
    assert exc.value.plan is not None and not exc.value.plan.feasible
    assert "C4" in exc.value.plan.violated and exc.value.plan.reasons


def test_pile_out_of_reach_is_refused_with_the_reason():
    with pytest.raises(StartPoseError, match=r"toe of the pile at y = 3.\d\d m is beyond the dipper's reach"):
        plan_dig(pile(toe_y_m=3.6), RIG, "ptp")
    with pytest.raises(StartPoseError, match="no pile face in the dig plane x = 1 m: the surface rises only"):
        plan_dig(pile(crest_m=0.05), RIG, "ptp")


def test_fixed_start_must_be_at_the_toe():
    surf = pile()
    toe = toe_of(surf)
    with pytest.raises(StartPoseError, match="from the toe"):
        plan_dig(surf, RIG, "ptp", start_yz_m=(toe[0] + 0.4, 0.0))
    # the rig's fixed start (2.3, 0.05) of the default file is checked the same way
    fixed = parse_rig('[dig]\nstart = "fixed"\nstart_y_m = 3.0\n')
    with pytest.raises(StartPoseError, match="toe_tolerance_m"):
        plan_dig(surf, fixed, "ptp")
    p = plan_dig(surf, RIG_LONG, "ptp", start_yz_m=(toe[0] + 0.03, 0.05), check=False)
    assert p.start.source == "fixed" and p.start_yz_m == (pytest.approx(toe[0] + 0.03), 0.05)
    assert p.start.distance_to_toe_m < RIG.dig.toe_tolerance_m


@pytest.mark.parametrize("method", ["tvp", "ls"])
def test_baselines_run_under_the_same_objective_and_constraints(method):
    p = plan_dig(pile(), RIG_LONG, method, check=False)
    assert p.method == method
    assert p.evaluations <= RIG_LONG.optimizer.max_evaluations
    assert set(p.constraints) == set(NAMES)
    J = (0.4 * (p.J1 - 8.0) / 16.0 + 0.3 * p.J2 / 2.0 + 0.3 * p.J3 / 0.03)
    assert p.J == pytest.approx(J, rel=1e-9)
    assert p.feasible == (p.violated == [])
    s = p.series
    assert abs(s["rope_speed_m_s"][0]) < 1e-9 and abs(s["handle_speed_m_s"][-1]) < 1e-9


def test_unknown_method_is_a_user_error():
    with pytest.raises(PlanError, match="unknown planning method"):
        plan_dig(pile(), RIG, "spline")


def _cloud_file(tmp_path, surface: Surface):
    x, y = np.meshgrid(np.linspace(-2.0, 4.0, 61), np.linspace(1.2, 4.2, 121))
    z = surface(x, y)
    path = tmp_path / "pile.npy"
    np.save(path, np.column_stack([x.ravel(), y.ravel(), z.ravel()]))
    return path


def test_hil_plan_infeasible_dig_exits_2_writes_the_plan_for_inspection_and_no_setpoints(tmp_path, capsys):
    from hil.cli import main
    from planner.plan_json import read_plan_json

    cloud = _cloud_file(tmp_path, pile(toe_y_m=2.9, face_deg=60.0, crest_m=0.3))
    out = tmp_path / "out"
    assert main(["plan", str(cloud), "--out", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "infeasible" in err and "C4" in err and "no setpoints exported" in err
    assert "face is too low or too far" in err
    assert not (out / "setpoints.csv").exists()
    pf = read_plan_json(out / "plan.json")
    assert pf.feasible is False and pf.reasons and "C4" in pf.entry["violated"]


def test_hil_plan_all_on_the_sample_pile_writes_plan_setpoints_figures_and_table(tmp_path, capsys):
    from hil.cli import main

    rig = tmp_path / "rig.toml"
    # the paper's setup (Table 3's box, one start): PTP is feasible on the sample pile with C9 on
    # the crowd motor (docs/deviations.md)
    rig.write_text('[bounds]\npreset = "paper"\n')
    out = tmp_path / "out"
    assert main(["plan", "--rig", str(rig), "--method", "all", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| PTP (6-D poly) |" in printed and "| TVP |" in printed and "| LS |" in printed
    doc = json.loads((out / "plan.json").read_text())
    assert doc["exported"] == "ptp" and [e["method"] for e in doc["plans"]] == ["ptp", "tvp", "ls"]
    ptp = doc["plans"][0]
    assert ptp["feasible"] and 0.8 <= ptp["fill_factor"] <= 1.1
    assert ptp["surface_fit"]["k"] == 6 and ptp["surface_fit"]["r2"] > 0.95
    assert set(ptp["constraints"]) == set(NAMES)
    prof = SetpointProfile.read_csv(out / "setpoints.csv")
    assert prof.duration_s == pytest.approx(ptp["t_f_s"], abs=1e-4)
    for name in ("fig11_convergence.png", "fig12_ptp.png", "fig12_tvp.png", "fig12_ls.png", "table5.md"):
        assert (out / name).stat().st_size > 1000 or name == "table5.md"
    assert "PTP" in (out / "table5.md").read_text()


def test_plan_dig_on_points_fits_the_surface_and_reports_the_fit():
    x, y = np.meshgrid(np.linspace(-2.0, 4.0, 61), np.linspace(1.2, 4.2, 121))
    surf = pile()
    points = np.column_stack([x.ravel(), y.ravel(), surf(x, y).ravel()])
    p = plan_dig(points, RIG_LONG, "ptp", k=8, check=False)
    assert p.surface_fit is not None and p.surface_fit.k == 8 and p.surface_fit.r2 > 0.99
    fit = p.to_json_dict()["surface_fit"]
    assert fit["k"] == 8 and fit["rmse_m"] < 0.05
    assert p.surface.k == 8


def test_hil_plan_start_option_is_checked(tmp_path, capsys):
    from hil.cli import main

    cloud = _cloud_file(tmp_path, pile())
    assert main(["plan", str(cloud), "--start", "1.9", "--out", str(tmp_path / "a")]) == 2
    assert "expected Y,Z" in capsys.readouterr().err
    assert main(["plan", str(cloud), "--start", "3.3,0.0", "--out", str(tmp_path / "b")]) == 2
    assert "from the toe" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_hil_plan_errors_name_the_cloud_file_and_a_zero_order_is_refused(tmp_path, capsys):
    from hil.cli import main

    far = tmp_path / "far_pile.npy"
    x, y = np.meshgrid(np.linspace(20.0, 30.0, 30), np.linspace(20.0, 30.0, 30))
    np.save(far, np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]))
    assert main(["plan", str(far), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert str(far) in err and "crop box" in err
    cloud = _cloud_file(tmp_path, pile())
    assert main(["plan", str(cloud), "--k", "0", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "order k must be at least 1" in err and str(cloud) in err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_start_pose_or_constraint_value_that_is_not_a_number_is_never_accepted():
    from planner.constraints import ConstraintSet, limits_and_scales

    with pytest.raises(StartPoseError, match="must be finite"):
        plan_dig(pile(), RIG, "ptp", start_yz_m=(float("nan"), 0.0))
    # TOML spells them nan and inf: the rig refuses them by key (they pass gt/lt bounds)
    for text, key in (('[dig]\nstart = "fixed"\nstart_y_m = nan\n', "dig.start_y_m"),
                      ("[limits]\nV_n_m3 = inf\n", "limits.V_n_m3"),
                      ("[material]\nK1_Pa = inf\n", "material.K1_Pa")):
        with pytest.raises(RigError, match=rf"{key}: Input should be a finite number"):
            parse_rig(text, "rig.toml")
    lim, scale = limits_and_scales(RIG.limits, RIG.drives.crowd)
    values = lim.copy()  # every quantity exactly at its limit: met
    assert ConstraintSet(values, lim, scale).violated(0.01) == []
    values[9] = float("nan")  # a degenerate dig gives no hoist force
    assert ConstraintSet(values, lim, scale).violated(0.01) == ["C10"]


def test_cobyla_runs_again_when_it_converges_beyond_the_tolerance(monkeypatch):
    # TVP with Table 3's box on the sample pile: COBYLA's linear models miss where the trapezoids
    # bend (the switching times) and it converges a few tenths of the tolerance beyond it; run
    # once, the plan fell back to an early iterate. Run again with a wider margin, it ends inside.
    import functools

    import planner.plan
    from planner.cloud import load_sample_pile
    from planner.optimize import DigProblem

    paper = RIG.model_copy(update={"bounds": RIG.bounds.model_copy(update={"preset": "paper"})})
    pile_ = prepare_pile(load_sample_pile(), paper)
    plan = plan_dig(pile_, paper, "tvp", check=False)
    tol = paper.optimizer.constraint_tolerance
    assert plan.feasible and "run again" in plan.solver_message
    assert plan.evaluations <= paper.optimizer.max_evaluations  # the same budget
    # the failing case: COBYLA once, ending beyond the tolerance
    monkeypatch.setattr(planner.plan, "DigProblem", functools.partial(DigProblem, retargets=0))
    once = plan_dig(pile_, paper, "tvp", check=False)
    assert "run again" not in once.solver_message and once.history_violation[-1] > tol
    assert plan.J < once.J - 0.02
