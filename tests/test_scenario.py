"""Scenario files: defaults, paths relative to the file, limit overrides, errors naming the key."""

from __future__ import annotations

import pytest

from hil.rig import RigError
from hil.scenario import ScenarioError, load_scenario


def test_embedded_default_scenario_plans_the_sample_pile_through_the_fmu():
    s = load_scenario(None)
    assert s.link == "fmu:" and s.method == "ptp" and s.cloud is None and s.setpoints is None
    assert s.cycle_s == s.rig.plc.cycle_s == 0.01
    assert s.limits == s.rig.comparison


def test_paths_are_relative_to_the_scenario_and_overrides_apply(tmp_path):
    (tmp_path / "rigs").mkdir()
    (tmp_path / "rigs" / "bench.toml").write_text("[plc]\ncycle_s = 0.005\n")
    (tmp_path / "pile.xyz").write_text("0 0 0\n")
    f = tmp_path / "dig.toml"
    f.write_text('[scenario]\nrig = "rigs/bench.toml"\ncloud = "pile.xyz"\nmethod = "tvp"\n'
                 'link = "modbus-tcp://127.0.0.1:5020"\n[limits]\nspeed_rmse_pct_max = 4.0\n')
    s = load_scenario(f)
    assert s.cloud == tmp_path / "pile.xyz"
    assert s.rig.source == str(tmp_path / "rigs" / "bench.toml")
    assert s.cycle_s == 0.005  # from the rig, since the scenario leaves it at 0
    assert s.limits.speed_rmse_pct_max == 4.0 and s.limits.force_rmse_pct_max == s.rig.comparison.force_rmse_pct_max
    assert load_scenario(f, link="fmu:", realtime=False).link == "fmu:"


@pytest.mark.parametrize(
    "text, expected",
    [
        ('[scenario]\nlinc = "fmu:"\n', "scenario.linc: unknown key"),
        ('[scenario]\nmethod = "rrt"\n', "scenario.method"),
        ("[scenario]\ncycle_s = -0.01\n", "scenario.cycle_s"),
        ('[scenario]\ncloud = "missing.ply"\n', "scenario.cloud"),
        ("[scenario]\n[limits]\nspeed_rmse = 3\n", "limits: speed_rmse: unknown key"),
        ("[scenario]\n[limits]\nspeed_rmse_pct_max = -3\n", "speed_rmse_pct_max"),
        ('[scenario]\nrig = "nope.toml"\n', "rig file not found"),
        ("[scenario\n", "not valid TOML"),
    ],
)
def test_bad_scenarios_name_the_file_and_key(tmp_path, text, expected):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError if "rig file" not in expected else RigError) as err:
        load_scenario(f)
    assert expected in str(err.value)
    assert "bad.toml" in str(err.value) or "nope.toml" in str(err.value)
