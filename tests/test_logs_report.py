"""Reports, the `hil report` / `hil compare` commands and the Foxglove layout."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from hil.cli import main as hil_main
from logs.compare import compare_run
from logs.limits import Comparison
from logs.reader import read_recording
from logs.report import write_compare_report, write_report
from logs.schemas import SCHEMAS
from logs.synthetic import Response, record_synthetic_run, synthetic_profile

ROOT = Path(__file__).resolve().parents[1]
PROFILE = synthetic_profile(3.0)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    good = record_synthetic_run(d / "good.mcap", PROFILE, Response(), metadata={"planner": "ptp", "plan_J": "0.6114"})
    bad = record_synthetic_run(d / "bad.mcap", PROFILE, Response(speed_gain=0.5), metadata={"planner": "tvp"},
                               events=((1.0, "error", "watchdog", "PLC watchdog tripped"),))
    return d, good, bad


def test_write_report_is_self_contained_and_has_the_metric_table(runs, tmp_path):
    _, good, _ = runs
    rec = read_recording(good)
    comp = compare_run(rec, Comparison(speed_rmse_pct_max=10, force_rmse_pct_max=25, speed_lag_s_max=0.5,
                                       fill_factor_error_max=0.1, timing_p99_lateness_s_max=0.005, overruns_pct_max=0.5))
    paths = write_report(rec, comp, tmp_path / "rep")
    assert {"html", "fig14", "fig15", "timing", "junit", "metrics"} <= set(paths)
    for key in ("fig14", "fig15", "timing"):
        assert paths[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = paths["html"].read_text()
    # Self-contained: figures embedded, nothing fetched from elsewhere (no external image,
    # script or stylesheet); the one link goes to the interactive page beside it.
    assert html.count("data:image/png;base64,") == 3
    assert not re.search(r'src="(?!data:)', html) and "<link" not in html and "<script" not in html
    assert re.findall(r'href="([^"]*)"', html) == ["report_interactive.html"]
    assert (paths["html"].parent / "report_interactive.html").exists()
    assert "hoist_speed.rmse_pct" in html and "PASS" in html
    assert "0.6114" in html  # run metadata shown
    doc = json.loads(paths["metrics"].read_text())
    assert doc["passed"] is True and any(m["name"] == "crowd_speed.lag_s" for m in doc["metrics"])
    assert ET.parse(paths["junit"]).getroot().get("failures") == "0"


def test_hil_report_prints_pass_fail_and_exit_codes(runs, tmp_path, capsys):
    _, good, bad = runs
    assert hil_main(["report", str(good), "--out", str(tmp_path / "g")]) == 0
    out = capsys.readouterr().out
    assert "PASS  hoist_speed.rmse_pct" in out and "complete" in out and str(tmp_path / "g") in out
    assert hil_main(["report", str(bad), "--out", str(tmp_path / "b")]) == 1
    out = capsys.readouterr().out
    assert "FAIL  hoist_speed.rmse_pct" in out and "FAIL  events.errors" in out and "FAIL:" in out
    root = ET.parse(tmp_path / "b" / "junit.xml").getroot()
    assert int(root.get("failures")) == 3


def test_hil_report_limits_from_rig_file_and_attached_scenario(runs, tmp_path, capsys):
    _, good, _ = runs
    rig = tmp_path / "strict.toml"
    rig.write_text("[comparison]\nspeed_rmse_pct_max = 0.01\n")
    assert hil_main(["report", str(good), "--rig", str(rig), "--out", str(tmp_path / "s")]) == 1
    assert f"limits from {rig}" in capsys.readouterr().out
    # A scenario attached to the recording overrides the rig's limits, as it did in the run.
    from logs.recorder import Recorder

    path = tmp_path / "scen.mcap"
    with Recorder(path, {}) as rec:
        rec.attach("scenario.toml", b"[scenario]\nname = 'x'\n[limits]\noverruns_pct_max = 100\n", "application/toml")
        for k in range(3):
            rec.timing(k, cycle=k, scheduled_s=k * 0.01, lateness_s=0.0, write_rtt_s=0.0, read_rtt_s=0.0, work_s=0.0,
                       overrun=True)
    hil_main(["report", str(path), "--out", str(tmp_path / "sc")])
    out = capsys.readouterr().out
    assert "PASS  timing.overruns_pct" in out and "scenario.toml" in out
    bad_rig = tmp_path / "bad.toml"
    bad_rig.write_text("[comparison]\nspeed_rmse_pct_max = -1\n")
    assert hil_main(["report", str(good), "--rig", str(bad_rig)]) == 2
    # An attached scenario whose limits are not a table is a message naming it, not a traceback.
    odd = tmp_path / "odd.mcap"
    with Recorder(odd, {}) as rec:
        rec.attach("scenario.toml", b"limits = 3\n", "application/toml")
    capsys.readouterr()
    assert hil_main(["report", str(odd), "--out", str(tmp_path / "odd")]) == 2
    assert "odd.mcap:scenario.toml: [limits] not usable" in capsys.readouterr().err


def test_hil_report_into_a_folder_it_cannot_make_is_a_message_naming_it(runs, tmp_path, capsys):
    _, good, _ = runs
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    capsys.readouterr()
    assert hil_main(["report", str(good), "--out", str(blocker / "report")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil report: error: ") and str(blocker / "report") in err
    assert "Traceback" not in err


def test_hil_compare_overlays_runs_and_tabulates_them(runs, tmp_path, capsys):
    _, good, bad = runs
    out_dir = tmp_path / "cmp"
    rc = hil_main(["compare", str(good), str(bad), "--out", str(out_dir)])
    assert rc == 1  # the second run fails its limits
    out = capsys.readouterr().out
    assert re.search(r"^ptp\s+0\.61\s", out, re.M)  # J of the plan
    assert "ptp: PASS" in out and "tvp: FAIL" in out
    doc = json.loads((out_dir / "compare.json").read_text())
    assert [r["label"] for r in doc["runs"]] == ["ptp", "tvp"]
    assert doc["runs"][0]["rmse_vs_reference"]["hoist_speed_rpm"] == 0.0
    assert doc["runs"][1]["rmse_vs_reference"]["hoist_speed_rpm"] > 100
    assert (out_dir / "fig16_overlay.png").read_bytes()[:4] == b"\x89PNG"
    assert "data:image/png;base64," in (out_dir / "compare.html").read_text()
    assert hil_main(["compare", str(good), str(bad), "--label", "only-one"]) == 2


def test_compare_report_labels_duplicates_apart(runs, tmp_path):
    _, good, _ = runs
    rec = read_recording(good)
    paths = write_compare_report([rec, rec], tmp_path / "dup")
    labels = [r["label"] for r in json.loads(paths["json"].read_text())["runs"]]
    assert labels == ["ptp", "ptp #2"]


def test_foxglove_layout_plots_figs_14_and_15_from_fields_that_exist():
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    topics = [cfg["topicPath"] for cfg in layout["configById"].values() if "topicPath" in cfg]
    for path in paths:
        topic, fieldname = path.split(".", 1)
        assert fieldname in SCHEMAS[topic]["properties"], path
    for t in topics:
        assert t in SCHEMAS
    for sig in ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N"):
        assert f"/plan.{sig}" in paths and f"/feedback.{sig}" in paths
    # Panel titles under the key current Foxglove reads (Plot's `title` is deprecated), and the
    # units in every series' legend label, where they stay visible whatever the title shows.
    for panel_id, cfg in layout["configById"].items():
        if not panel_id.startswith("Tab!"):
            assert "title" not in cfg and cfg["foxglovePanelTitle"], panel_id
        for p in cfg.get("paths", []):
            assert re.search(r" / \S+$", p["label"]), (panel_id, p["label"])
    # Every panel the layout tree names is configured.
    tree = json.dumps(layout["configById"]["Tab!main"]["tabs"]) + json.dumps(layout["layout"])
    for panel_id in re.findall(r'"([A-Za-z]+![A-Za-z0-9]+)"', tree):
        assert panel_id in layout["configById"], panel_id


def test_compare_of_runs_from_one_planner_labels_them_by_their_folders(tmp_path, capsys):
    """Two bench runs of the same PTP plan are told apart everywhere: table, JSON, JUnit, plot."""
    paths = []
    for name, gain in (("bench-1", 1.0), ("bench-2", 0.5)):
        paths.append(record_synthetic_run(tmp_path / name / "run.mcap", PROFILE, Response(speed_gain=gain),
                                          metadata={"planner": "ptp"}))
    out_dir = tmp_path / "cmp"
    assert hil_main(["compare", *map(str, paths), "--out", str(out_dir)]) == 1
    out = capsys.readouterr().out
    assert "bench-1: PASS" in out and "bench-2: FAIL" in out
    assert [r["label"] for r in json.loads((out_dir / "compare.json").read_text())["runs"]] == ["bench-1", "bench-2"]
    suites = [s.get("name") for s in ET.parse(out_dir / "junit.xml").getroot().findall("testsuite")]
    assert suites == ["bench-1", "bench-2"]
    html = (out_dir / "compare.html").read_text()
    assert "bench-2: planned against actual (FAIL)" in html and ">ptp<" not in html
