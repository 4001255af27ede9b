"""The rig's two plant sets end to end: a run says which plant ran, the `ideal` set is held to
its tight limits (and passes: the plant is the planner's model), and those limits fail the
`machine` plant (they can fail)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from hil.runner import FINISHED
from hil.scenario import load_scenario
from hil.session import make_plan, run_session
from logs.compare import compare_run
from logs.reader import read_recording


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    return make_plan(load_scenario(None), tmp_path_factory.mktemp("plan"))


def scenario_with(tmp_path, plant_set):
    (tmp_path / "rig.toml").write_text(f'[plant]\nset = "{plant_set}"\n')
    (tmp_path / "scenario.toml").write_text('[scenario]\nrig = "rig.toml"\nrealtime = false\nsettle_s = 0.5\n')
    return load_scenario(tmp_path / "scenario.toml")


def test_the_ideal_set_has_the_tight_limits_over_the_comparison(tmp_path):
    machine = load_scenario(None)
    ideal = scenario_with(tmp_path, "ideal")
    assert machine.rig.plant_set == "machine" and ideal.rig.plant_set == "ideal"
    assert machine.limits == machine.rig.comparison
    over = ideal.rig.plant.ideal_limits
    assert ideal.limits.fill_factor_error_max == over.fill_factor_error_max < machine.limits.fill_factor_error_max
    assert ideal.limits.force_rmse_pct_max == over.force_rmse_pct_max < machine.limits.force_rmse_pct_max
    assert ideal.limits.timing_p99_lateness_s_max == machine.limits.timing_p99_lateness_s_max  # not overridden


def test_an_ideal_run_passes_its_tight_limits_and_says_so(planned, tmp_path):
    scenario = scenario_with(tmp_path, "ideal")
    result = run_session(scenario, tmp_path / "run", planned=planned, progress=False)
    assert result.run.outcome == FINISHED, result.run.message
    rec = read_recording(result.recording)
    assert rec.metadata["plant_set"] == "ideal" and "ideal plant set" in rec.metadata["plant"]
    comp = result.report["comparison"]
    assert comp.passed, [m.name for m in comp.failures]
    assert comp["fill_factor.error"].limit == 0.03 and comp["energy.error_pct"].value < 5.0
    assert "ideal plant set" in (tmp_path / "run" / "report.html").read_text()


def test_the_machine_run_fails_the_ideal_limits(planned, tmp_path):
    scenario = replace(load_scenario(None), realtime=False, settle_s=0.5)
    result = run_session(scenario, tmp_path / "run", planned=planned, progress=False)
    rec = read_recording(result.recording)
    assert rec.metadata["plant_set"] == "machine" and "machine plant set" in (tmp_path / "run" / "report.html").read_text()
    assert result.report["comparison"].passed, [m.name for m in result.report["comparison"].failures]
    strict = compare_run(rec, scenario_with(tmp_path, "ideal").limits)
    failed = {m.name for m in strict.failures}
    assert {"fill_factor.error", "crowd_force.rmse_pct"} <= failed
