"""`hil campaign`: a small campaign on a Dask LocalCluster, resumed, with a crashing and a hanging
case that fail alone; results a person (summary.html) and a program (results.parquet, junit.xml)
can read."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from hil.campaign import CampaignError, CaseProcess, load_campaign, run_campaign
from hil.cli import main as hil_main
from planner.cloud import load_sample_pile


def write_campaign(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "campaign.toml"
    p.write_text(body)
    return p


@pytest.fixture(scope="module")
def shifted_pile(tmp_path_factory) -> Path:
    """The sample pile 5 cm further away and 3 cm lower: a second pile with its own content hash."""
    d = tmp_path_factory.mktemp("piles")
    pts = load_sample_pile() + np.array([0.0, 0.05, -0.03])
    path = d / "shifted.npy"
    np.save(path, pts)
    return path


@pytest.fixture(scope="module")
def campaign_run(tmp_path_factory, shifted_pile):
    """2 piles x 3 planners x 2 seeds = 12 cases on a 2-worker LocalCluster."""
    d = tmp_path_factory.mktemp("campaign")
    shutil.copy(shifted_pile, d / "shifted.npy")
    path = write_campaign(d, """
[campaign]
name = "ci smoke"
clouds = ["sample", "*.npy"]
methods = ["ptp", "tvp", "ls"]
seeds = [1, 2]
settle_s = 0.3
""")
    camp = load_campaign(path)
    result = run_campaign(camp, d / "out", workers=2, progress=False)
    return camp, result, d


def test_every_case_runs_and_the_results_are_readable(campaign_run):
    camp, result, d = campaign_run
    assert len(camp.cases) == 12 and result.ran == 12 and not result.interrupted
    # Every case ran to a verdict, and the campaign's row says what the case's own report says
    # (whether a pile passes the machine plant's limits is the plant's business, not the campaign's).
    assert all(r["verdict"] in ("PASS", "FAIL") for r in result.rows), [(r["label"], r.get("error")) for r in result.rows]
    for r in result.rows:
        own = json.loads((Path(r["case_dir"]) / "metrics.json").read_text())
        assert r["verdict"] == ("PASS" if own["passed"] else "FAIL"), r["label"]
        failed = {m["name"] for m in own["metrics"] if m["passed"] is False}
        assert set(filter(None, r["failed_metrics"].split(", "))) == failed
    t = pq.read_table(d / "out" / "results.parquet")
    assert t.num_rows == 12
    cols = t.column_names
    for c in ("cloud", "method", "seed", "plan_feasible", "J", "fill_planned", "fill_actual", "hoist_speed_rmse_pct",
              "energy_error_pct", "verdict", "error", "wall_s", "case_dir", "report"):
        assert c in cols, c
    assert sorted(set(t.column("cloud").to_pylist())) == ["sample", "shifted"]
    assert t.schema.field("J").type == "double" and t.schema.field("seed").type == "int64"
    # Each case is a full run: its own folder with the recording and the report.
    for r in result.rows:
        case_dir = Path(r["case_dir"])
        assert (case_dir / "run.mcap").exists() and (case_dir / "report.html").exists()
        assert (case_dir / "scenario.toml").exists() and (case_dir / "rig.toml").exists()
        # The interactive reports share the campaign's one copy of plotly.
        assert 'src="../../plotly.min.js"' in (case_dir / "report_interactive.html").read_text()
        assert not (case_dir / "plotly.min.js").exists()
        assert r["isolated"] is True and r["worker"].startswith("tcp://127.0.0.1:")
    assert (d / "out" / "plotly.min.js").stat().st_size > 1_000_000
    # Two workers did the work.
    assert len({r["worker"] for r in result.rows}) == 2
    root = ET.parse(d / "out" / "junit.xml").getroot()
    cases = root.findall("testsuite/testcase")
    assert len(cases) == 12 and root.get("errors") == "0"
    assert int(root.get("failures")) == sum(r["verdict"] == "FAIL" for r in result.rows)
    html = (d / "out" / "summary.html").read_text()
    assert "By planner" in html and "Table 5 over all piles" in html and "Worst cases" in html
    assert html.count('href="cases/') == 10  # the ten worst cases linked to their reports


def test_a_rerun_resumes_and_a_missing_case_is_run_again(campaign_run):
    camp, result, d = campaign_run
    again = run_campaign(load_campaign(d / "campaign.toml"), d / "out", workers=1, progress=False)
    assert again.ran == 0 and again.skipped == 12
    assert [r["case"] for r in again.rows] == [r["case"] for r in result.rows]
    gone = Path(result.rows[4]["case_dir"]) / "result.json"
    gone.unlink()
    third = run_campaign(load_campaign(d / "campaign.toml"), d / "out", workers=1, progress=False)
    assert third.ran == 1 and third.skipped == 11 and gone.exists()


def test_case_keys_follow_the_inputs(tmp_path, shifted_pile):
    shutil.copy(shifted_pile, tmp_path / "a.npy")
    shutil.copy(shifted_pile, tmp_path / "b.npy")
    base = '[campaign]\nclouds = ["a.npy", "b.npy"]\nmethods = ["ptp"]\nseeds = [1]\n'
    c = load_campaign(write_campaign(tmp_path, base))
    assert len(c.cases) == 1  # same content, same case (keyed by the cloud's content, not its name)
    c2 = load_campaign(write_campaign(tmp_path, base + '[[vary]]\nkey = "material.psi"\nvalues = [0.3, 0.4]\n'))
    assert len({k.key for k in c2.cases}) == 2 and c.cases[0].key in {k.key for k in c2.cases}
    assert c2.cases[0].rig_overrides["material.psi"] == 0.3


@pytest.mark.parametrize("body, message", [
    ('[campaign]\nclouds = ["nope/*.ply"]\n', "matches no file"),
    ('[campaign]\nmethods = ["zig"]\n', "campaign.methods.0"),
    ('[campaign]\n[[vary]]\nkey = "material.K1_Pax"\nvalues = [1.0]\n', "material.K1_Pax: no such rig key"),
    ('[campaign]\n[[vary]]\nkey = "material.psi"\nvalues = [-1.0]\n', "material.psi"),
    ('[campaign]\nseeds = []\n', "campaign.seeds"),
    ('[campaign]\nbogus = 1\n', "campaign.bogus: unknown key"),
])
def test_bad_campaign_files_name_the_key(tmp_path, body, message):
    with pytest.raises(CampaignError, match=message):
        load_campaign(write_campaign(tmp_path, body))


def test_hil_campaign_cli_errors_are_one_line(tmp_path, capsys):
    assert hil_main(["campaign", str(write_campaign(tmp_path, '[campaign]\nmethods = ["zig"]\n')),
                     "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "campaign.methods" in err and "Traceback" not in err


def test_a_crashing_and_a_hanging_case_fail_alone_and_the_campaign_goes_on(tmp_path):
    path = write_campaign(tmp_path, """
[campaign]
name = "faulty plant"
clouds = ["sample"]
methods = ["ls"]
seeds = [13, 1]
settle_s = 0.2

[[case]]
method = "ls"
seed = 14
timeout_s = 5
""")
    result = run_campaign(load_campaign(path), tmp_path / "out", workers=1, progress=False,
                          target="campaign_cases:crash_or_hang")
    by_seed = {r["seed"]: r for r in result.rows}
    assert by_seed[13]["verdict"] == "ERROR" and "signal 11" in by_seed[13]["error"]
    assert by_seed[14]["verdict"] == "ERROR" and "timed out after 5 s" in by_seed[14]["error"]
    assert by_seed[1]["verdict"] == "PASS"  # on the same worker, after the crash
    assert result.exit_code == 1
    root = ET.parse(tmp_path / "out" / "junit.xml").getroot()
    assert root.get("errors") == "2"
    # Errored cases are not finished: a rerun runs them again, and only them (the campaign
    # without the hanging case: the other cases keep their keys).
    path.write_text(path.read_text().split("[[case]]")[0])
    again = run_campaign(load_campaign(path), tmp_path / "out", workers=1, progress=False,
                         target="campaign_cases:crash_or_hang")
    assert again.skipped == 1 and again.ran == 1 and again.rows[0]["verdict"] == "ERROR"


def test_the_case_process_restarts_after_a_crash():
    proc = CaseProcess()
    try:
        dead = proc.run({"seed": 13}, "/nonexistent", None, 30, "campaign_cases:crash_or_hang")
        assert dead["verdict"] == "ERROR" and "signal 11" in dead["error"]
        err = proc.run({"seed": 2, "bad": True}, "/nonexistent", None, 30, "campaign_cases:crash_or_hang")
        assert err["verdict"] == "ERROR" and "KeyError" in err["error"]  # a new process, and a Python error is data
    finally:
        proc.close()


SUITE = """
[scenario]
name = "site faults"

[[faults]]
name = "hoist setpoint stuck"
kind = "stuck"
signal = "hoist"
at_s = 1.0
duration_s = 2.0
expect = "alarm"
event = "tracking"
within_s = 1.6

[[faults]]
name = "tiny offset"                 # too small to be noticed: its expected alarm never comes
kind = "offset"
signal = "hoist"
value = 0.01
at_s = 1.0
duration_s = 1.0
expect = "alarm"
event = "tracking"
within_s = 0.5
"""


def test_rig_fragments_and_fault_suites_are_axes(tmp_path, capfd):
    (tmp_path / "heavy.toml").write_text("[material]\nK1_Pa = 60000.0\n")
    (tmp_path / "site.toml").write_text(SUITE)
    path = write_campaign(tmp_path, """
[campaign]
name = "fragments x faults"
clouds = ["sample"]
methods = ["ptp"]
rigs = ["base", "heavy.toml"]
faults = ["site.toml"]
settle_s = 0.2
""")
    camp = load_campaign(path)
    assert len(camp.cases) == 4 and len({c.key for c in camp.cases}) == 4
    assert hil_main(["campaign", str(path), "--out", str(tmp_path / "out"), "--workers", "2"]) == 1
    cap = capfd.readouterr()
    assert "4 of 4 cases finished" in cap.out + cap.err
    assert "INFO distributed" not in cap.err  # the scheduler's chatter does not bury the command's lines
    result = run_campaign(camp, tmp_path / "out", workers=1, progress=False)  # resumed: the rows
    assert result.ran == 0
    rows = {(r["rig"], r["fault"]): r for r in result.rows}
    assert set(rows) == {(rig, f) for rig in ("base", "heavy") for f in ("site: hoist setpoint stuck", "site: tiny offset")}
    # The fragment took effect: the heavier material plans another dig, and its rig file says so.
    assert rows[("base", "site: tiny offset")]["J"] != rows[("heavy", "site: tiny offset")]["J"]
    assert "K1_Pa = 60000.0" in (Path(rows[("heavy", "site: tiny offset")]["case_dir"]) / "rig.toml").read_text()
    for rig in ("base", "heavy"):
        stuck, tiny = rows[(rig, "site: hoist setpoint stuck")], rows[(rig, "site: tiny offset")]
        # A fault case's verdict is its reaction's: the stuck setpoint is caught in time ...
        assert stuck["verdict"] == "PASS" and 0 < stuck["fault_reaction_s"] <= 1.6, stuck
        # ... and an expected reaction that never comes fails the case.
        assert tiny["verdict"] == "FAIL" and tiny["failed_metrics"] == "fault reaction (alarm)", tiny
        # The case folder reruns by hand: its scenario carries the fault.
        from hil.scenario import load_scenario

        sc = load_scenario(Path(stuck["case_dir"]) / "scenario.toml")
        assert [f.label for f in sc.faults] == ["hoist setpoint stuck"]
    t = pq.read_table(tmp_path / "out" / "results.parquet")
    assert {"rig", "fault", "fault_expect", "fault_reaction_s"} <= set(t.column_names)
    html = (tmp_path / "out" / "summary.html").read_text()
    assert "By rig fragment" in html and "By fault" in html
    root = ET.parse(tmp_path / "out" / "junit.xml").getroot()
    assert int(root.get("failures")) == sum(r["verdict"] == "FAIL" for r in result.rows) >= 2
    assert result.exit_code == 1


@pytest.mark.parametrize("files, body, message", [
    ({}, 'rigs = ["nope/*.toml"]', "campaign.rigs: 'nope/\\*.toml' matches no file"),
    ({"bad.toml": "[material]\nK1_Pax = 1.0\n"}, 'rigs = ["bad.toml"]', "material.K1_Pax: unknown key"),
    ({"bad.toml": "[material]\nK1_Pa = -1.0\n"}, 'rigs = ["bad.toml"]', "material.K1_Pa"),
    ({}, 'faults = ["nope.toml"]', "campaign.faults: 'nope.toml' matches no file"),
    ({"bus.toml": '[[faults]]\nkind = "latency"\nat_s = 1.0\ndelay_s = 0.01\nexpect = "alarm"\n'},
     'faults = ["bus.toml"]', "faults\\[1\\].*needs a Modbus TCP PLC.*link is fmu:"),
    ({"bad.toml": '[[faults]]\nkind = "offsett"\nat_s = 1.0\nexpect = "alarm"\n'},
     'faults = ["bad.toml"]', "bad.toml: faults\\[1\\].*offsett"),
    ({"empty.toml": '[scenario]\nname = "x"\n'}, 'faults = ["empty.toml"]', "no \\[\\[faults\\]\\]"),
])
def test_bad_fragments_and_suites_name_the_file_and_key(tmp_path, files, body, message):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(CampaignError, match=message):
        load_campaign(write_campaign(tmp_path, f"[campaign]\n{body}\n"))


def test_the_builtin_suite_is_an_axis_on_the_emulated_plc(tmp_path):
    camp = load_campaign(write_campaign(tmp_path, '[campaign]\nlink = "emulated-plc"\nfaults = ["builtin"]\n'))
    from hil.faults import builtin_suite_path
    from hil.scenario import load_scenario

    names = [f.label for f in load_scenario(builtin_suite_path()).faults]
    assert [c.fault_label for c in camp.cases] == [f"builtin: {n}" for n in names]
    # "none" is a case without a fault beside them, keyed apart from each.
    both = load_campaign(write_campaign(tmp_path, '[campaign]\nlink = "emulated-plc"\nfaults = ["none", "builtin"]\n'))
    assert both.cases[0].fault is None and both.cases[0].fault_label == ""
    assert len({c.key for c in both.cases}) == len(names) + 1
    assert {c.key for c in camp.cases} <= {c.key for c in both.cases}
    # The built-in suite has bus faults: through fmu: it is refused before anything runs.
    with pytest.raises(CampaignError, match="needs a Modbus TCP PLC"):
        load_campaign(write_campaign(tmp_path, '[campaign]\nfaults = ["builtin"]\n'))
