"""The rig file: the embedded default loads, bad files fail naming the key, the docs are current."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import main
from hil.rig import RigError, default_rig_text, load_rig, parse_rig
from hil.rig_docs import rig_markdown

ROOT = Path(__file__).resolve().parents[1]


def test_default_rig_has_the_papers_tables():
    rig = load_rig()
    assert rig.structure.L_m1_m == 1.04 and rig.structure.m_0_kg == 364.12  # Table 1
    assert rig.limits.F_ha_N == 38760.0 and rig.limits.V_n_m3 == 0.16  # Table 2
    assert rig.bounds.t_f_s == (8.0, 16.0)  # Table 3
    assert rig.objective.J3_kWh_m3 == (0.0, 0.03)  # Table 4
    assert rig.objective.weights == (0.4, 0.3, 0.3)
    assert rig.signal.range == "0-20mA" and rig.signal.deadband_rpm == 50.0
    assert rig.plc.cycle_s == 0.010


def test_effective_rig_round_trips_through_toml():
    rig = load_rig()
    again = parse_rig(rig.to_toml(), "shown.toml", merge_default=False)
    assert again.toml_dict() == rig.toml_dict()


def test_partial_rig_file_merges_over_the_default(tmp_path):
    f = tmp_path / "bench.toml"
    f.write_text("[drives.hoist]\ngear_ratio = 55.0\n[signal]\nrange = \"4-20mA\"\n")
    rig = load_rig(f)
    assert rig.drives.hoist.gear_ratio == 55.0
    assert rig.drives.crowd.gear_ratio == 45.3
    assert rig.signal.zero_mA == 4.0
    assert rig.source == str(f) and len(rig.sha256) == 64


@pytest.mark.parametrize(
    "text, expected",
    [
        ("[drives.hoist]\ngear_ratio = -1\n", "drives.hoist.gear_ratio"),
        ("[drives.hoist]\ngear_ration = 60\n", "drives.hoist.gear_ration: unknown key"),
        ("[nonsense]\nx = 1\n", "nonsense: unknown key"),
        ("[limits]\nV_n_m3 = \"big\"\n", "limits.V_n_m3"),
        ("[signal]\nrange = \"0-10V\"\n", "signal.range"),
        ("[bounds]\nt_f_s = [16.0, 8.0]\n", "t_f_s: lower bound"),
        ("[registers]\nheartbeat = 0\n", "overlaps hoist_setpoint_uA"),
        ("[registers]\nstatus_word = 7\n", "overlaps crowd_force_N"),
        ("[registers]\ncrowd_force_N = 65535\n", "runs past 65535"),
        ("[plc]\ncycle_s = 0.0\n", "plc.cycle_s"),
        ("[structure]\nboom_angle_deg = 95\n", "structure.boom_angle_deg"),
        ("[limits\n", "not valid TOML"),
        ("limits = 3\n", "limits: expected a table"),
    ],
)
def test_bad_rig_files_name_file_and_key(tmp_path, text, expected):
    f = tmp_path / "rig.toml"
    f.write_text(text)
    with pytest.raises(RigError) as err:
        load_rig(f)
    assert str(f) in str(err.value)
    assert expected in str(err.value)


def test_a_complete_rig_file_must_have_every_key(tmp_path):
    text = default_rig_text().replace("H_m = 1.45", "")
    with pytest.raises(RigError, match="structure.H_m: missing value"):
        parse_rig(text, "full.toml", merge_default=False)


def test_missing_rig_file_is_a_clear_error(tmp_path):
    with pytest.raises(RigError, match="rig file not found"):
        load_rig(tmp_path / "absent.toml")


def test_rig_check_cli_exit_codes(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text("[plc]\ncycle_s = 0.005\n")
    bad = tmp_path / "bad.toml"
    bad.write_text("[plc]\ncycle_s = -1\n")
    assert main(["rig", "check", str(good)]) == 0
    assert "OK" in capsys.readouterr().out
    assert main(["rig", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "plc.cycle_s" in err and "Traceback" not in err


def test_rig_show_prints_a_loadable_rig():
    out = subprocess.run([sys.executable, "-m", "hil", "rig", "show"], capture_output=True, text=True, check=True).stdout
    rig = parse_rig(out, "stdout", merge_default=False)
    assert rig.toml_dict() == load_rig().toml_dict()


def test_rig_docs_are_current_and_cover_every_key():
    doc = (ROOT / "docs" / "rig.md").read_text()
    assert doc == rig_markdown(), "docs/rig.md is stale: run `python -m hil.rig_docs > docs/rig.md`"
    for section, values in load_rig().toml_dict().items():
        items = values.items() if section != "drives" else values["hoist"].items()
        for key, _ in items:
            assert f"`{key}`" in doc, f"{section}.{key} is not documented"
