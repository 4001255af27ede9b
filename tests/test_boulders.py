"""Boulders where the scan shows them: found in generated scans (and none where there are none),
passed to the plant by `hil run` through the FMU's parameters, recorded, and dug into."""

import dataclasses
import json

import numpy as np
import pytest

from fmu.boulders import boulders_from_scan
from hil.rig import load_rig, parse_rig
from planner.pile_gen import generate_scan, pile_spec, write_scan

RIG = load_rig()
BOULDER_BIT = 1 << 14


def _old_parabola_detector(points, rig):
    """The previous method, kept here as the failing case: returns above a parabola in y fitted
    over the window, grouped along y (it reported kinks, the band's x-variation and noise tails)."""
    pts = points[np.abs(points[:, 0] - rig.dig.plane_x_m) <= 0.5 * rig.material.dipper_width_m]
    pts = pts[np.argsort(pts[:, 1])]
    y, z = pts[:, 1], pts[:, 2]
    half = 0.5 * rig.plant.boulder_scan_window_m
    lo, hi = np.searchsorted(y, y - half), np.searchsorted(y, y + half)
    ref = np.array([np.polyval(np.polyfit(y[a:b], z[a:b], 2), yi) if b - a > 3 else zi
                    for a, b, yi, zi in zip(lo, hi, y, z)])
    hit = z - ref > 0.05
    groups = np.split(np.flatnonzero(hit), np.flatnonzero(np.diff(y[hit]) > rig.plant.boulder_radius_m) + 1)
    return [g for g in groups if len(g) >= 8]


# piles without a boulder on which the old method reported one: a plain pile and a steep,
# strongly curved, dusty one
@pytest.mark.parametrize("overrides", [dict(seed=8), dict(seed=421, face_deg=72.0, toe_curve_per_m=0.12,
                                                           r_toe_m=0.05, dust_fraction=0.04)])
def test_a_pile_without_boulders_reports_none(overrides):
    seed = overrides.pop("seed")
    scan = generate_scan(pile_spec(seed, boulders=(), **overrides))
    assert boulders_from_scan(scan.points, RIG) == []
    assert _old_parabola_detector(scan.points, RIG), "the failing case: the old method sees a boulder here"


@pytest.mark.parametrize("seed, frac, h, r", [(203, 0.5, 0.2, 0.15), (217, 0.4, 0.25, 0.24), (12, 0.7, 0.15, 0.2)])
def test_a_planted_boulder_is_found_within_0_1_m(seed, frac, h, r):
    x0 = RIG.dig.plane_x_m
    plain = pile_spec(seed, boulders=())
    run_m = plain.crest_h_m / np.tan(np.radians(plain.face_deg))
    spec = pile_spec(seed, boulders=((x0 + 0.05, frac * run_m, h, r),))
    scan = generate_scan(spec)
    found = boulders_from_scan(scan.points, RIG)
    y_true = spec.toe_y_m + spec.toe_curve_per_m * 0.05 ** 2 + frac * run_m
    assert len(found) == 1, found
    b = found[0]
    assert abs(b.y_m - y_true) < 0.1
    # the median of the bump's returns, above a reference the bump lifts a little: below its top
    assert 0.4 * h < b.height_m <= h + 0.03
    assert b.radius_m >= b.height_m and b.z_m < float(scan.height_m(x0, b.y_m)) - 0.5 * b.radius_m
    # the rig key off: nothing
    off = parse_rig("[plant]\nboulders_from_scan = false\n")
    assert boulders_from_scan(scan.points, off) == []


def test_plan_json_carries_the_boulders_and_the_emulated_plc_reads_them(tmp_path):
    from argparse import Namespace

    from hil.commands.emulate_plc import EmulateArgsError, boulder_inputs
    from planner.plan_json import PlanFileError, read_plan_json
    from planner.surface import Surface

    doc = {"surface": Surface(np.array([[0.05, 1.2], [0.0, 0.0]]), 0.0, 1.0, 2.3, 1.0).to_dict(),
           "start": {"y_m": 2.0, "z_m": 0.0}}
    p = tmp_path / "plan.json"
    p.write_text(json.dumps({**doc, "scan": {"boulders": [{"y_m": 2.5, "z_m": 0.4, "radius_m": 0.2}]}}))
    pf = read_plan_json(p)
    assert pf.boulders == ({"y_m": 2.5, "z_m": 0.4, "radius_m": 0.2},)
    ns = Namespace(plan=str(p), boulders=None)
    assert boulder_inputs(ns, RIG) == [{"y_m": 2.5, "z_m": 0.4, "radius_m": 0.2}]
    assert boulder_inputs(ns, parse_rig("[plant]\nboulders_from_scan = false\n")) == []
    bad = tmp_path / "b.json"
    bad.write_text(json.dumps([{"y_m": "far"}]))
    with pytest.raises(EmulateArgsError, match="b.json"):
        boulder_inputs(Namespace(plan=None, boulders=str(bad)), RIG)
    p.write_text(json.dumps({**doc, "scan": {"boulders": {"y_m": 1}}}))
    with pytest.raises(PlanFileError, match="scan.boulders"):
        read_plan_json(p)


def test_hil_run_digs_into_the_boulder_the_scan_shows(tmp_path, fmu_path):
    """A generated pile with a boulder on the face where the dig passes, planned and run closed
    loop through `fmu:`: with `[plant] boulders_from_scan` the plant has the scan's boulder (the
    recording and report say so) and the resistance rises where the cut meets it; with the key
    off the same plan on the same pile meets nothing there."""
    from hil.scenario import load_scenario
    from hil.session import make_plan, run_session
    from logs.boulders import plant_boulders
    from logs.reader import read_recording

    plain = pile_spec(10, boulders=())
    y_b = plain.toe_y_m + 0.7  # mid-cut of this pile's plan (teeth y 2.17-3.22 m)
    spec = pile_spec(10, boulders=((RIG.dig.plane_x_m, 0.7, 0.25, 0.18),))
    write_scan(generate_scan(spec), tmp_path / "pile.npy")
    on = parse_rig("[plant]\nboulder_count = 0\n")  # no seeded ones: only the scan's
    off = parse_rig("[plant]\nboulder_count = 0\nboulders_from_scan = false\n")
    scenario = dataclasses.replace(load_scenario(None, link=f"fmu:{fmu_path}"), rig=on,
                                   clouds=(tmp_path / "pile.npy",), realtime=False)
    planned = make_plan(scenario, tmp_path / "on")
    assert len(planned.boulders) == 1 and abs(planned.boulders[0]["y_m"] - y_b) < 0.1
    runs = {}
    for name, rig in (("on", on), ("off", off)):
        res = run_session(dataclasses.replace(scenario, rig=rig), tmp_path / name, planned=planned, progress=False,
                          report=name == "on")
        runs[name] = read_recording(res.recording)
    boulders, known = plant_boulders(runs["on"])
    assert known == "the plant (in process)"
    assert [b["source"] for b in boulders] == ["scan"] and abs(boulders[0]["y_m"] - y_b) < 0.1
    assert plant_boulders(runs["off"])[0] == []
    html = (tmp_path / "on" / "report.html").read_text()
    assert "Boulders in the plant" in html and "scan" in html
    at = {}
    for name, rec in runs.items():
        fb = rec.feedback
        near = np.abs(fb["extra.teeth_y_m"] - boulders[0]["y_m"]) < boulders[0]["radius_m"]
        assert near.sum() > 5
        at[name] = float(np.mean(fb["extra.tangential_resistance_N"][near]))
        far = np.abs(fb["extra.teeth_y_m"] - boulders[0]["y_m"]) > boulders[0]["radius_m"] + 0.1
        at[name + "_far"] = float(np.mean(fb["extra.tangential_resistance_N"][far & (fb["extra.cut_depth_m"] > 0)]))
        at[name + "_bit"] = bool(np.any(fb["extra.plant_status_word"].astype(int) & BOULDER_BIT))
    assert at["on_bit"] and not at["off_bit"]
    assert at["on"] > 1.3 * at["off"]  # the rise at the boulder ...
    assert at["on_far"] == pytest.approx(at["off_far"], rel=0.1)  # ... and only there


def test_the_recording_says_which_boulders_a_plant_behind_a_link_had(fmu_path):
    """Behind an emulated PLC (hil demo) the runner asks a plant made with the same rig and FMU;
    without the FMU it records only the scan's boulders it sent, and says so."""
    from hil.session import Planned, plant_boulders_record
    from planner.surface import Surface

    face = Surface(np.array([[0.05, 1.2], [0.0, 0.0]]), 0.0, 1.0, 2.3, 1.0)
    planned = Planned(profile=None, surface=face, start_yz_m=(2.2, 0.1))
    sent = [{"y_m": 2.6, "z_m": 0.6, "radius_m": 0.2, "height_m": 0.2}]
    asked = plant_boulders_record(object(), sent, fmu_path, RIG, planned)
    rows = json.loads(asked["boulders"])
    assert asked["seeded"] == str(RIG.plant.boulder_count) and asked["scan"] == "1"
    assert rows[-1] == {"y_m": 2.6, "z_m": 0.6, "radius_m": 0.2, "source": "scan", "height_m": 0.2}
    only = plant_boulders_record(object(), sent, None, RIG, planned)
    assert only["scan"] == "1" and only["seeded"] == "0" and "scan only" in only["known"]
    ideal = plant_boulders_record(object(), sent, fmu_path, parse_rig('[plant]\nset = "ideal"\n'), planned)
    assert ideal["count"] == "0"  # the consistency check's plant has no boulders, and says so
