"""The pile corpus generator: deterministic, drawn within its ranges, its truth matches its
points, every cloud format round-trips through the project's readers, and `hil pile generate`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.cli import main
from planner.cloud import read_cloud, suffixes
from planner.pile_gen import RANGES, PileGenError, generate_scan, ground_m, pile_height, pile_spec, write_scan


@pytest.fixture(scope="module")
def scan5():
    return generate_scan(pile_spec(5))


def test_same_seed_same_points_other_seed_other_pile(scan5):
    again = generate_scan(pile_spec(5))
    assert np.array_equal(again.points, scan5.points)
    other = generate_scan(pile_spec(6))
    assert other.points.shape != scan5.points.shape or not np.array_equal(other.points, scan5.points)
    assert pile_spec(6) != pile_spec(5)


def test_draws_stay_in_their_ranges_and_cover_them():
    specs = [pile_spec(s) for s in range(40)]
    for name in ("face_deg", "toe_y_m", "crest_h_m", "pitch_deg", "dust_fraction", "keep_fraction"):
        lo, hi = RANGES[name]
        vals = np.array([getattr(s, name) for s in specs])
        assert vals.min() >= lo and vals.max() <= hi, name
        # 40 draws cover most of the range: not a constant, not a corner
        assert vals.max() - vals.min() > 0.7 * (hi - lo), name
    assert {len(s.boulders) for s in specs} == {0, 1, 2, 3}
    assert all(s.repose_deg <= s.face_deg for s in specs)


def test_overrides_change_only_what_they_name():
    base, steep = pile_spec(3), pile_spec(3, face_deg=70.0)
    assert steep.face_deg == 70.0 and steep.toe_y_m == base.toe_y_m and steep.pitch_deg == base.pitch_deg
    with pytest.raises(PileGenError, match="unknown parameter.*bogus"):
        pile_spec(3, bogus=1.0)
    with pytest.raises(PileGenError, match="face_deg"):
        pile_spec(3, face_deg=95.0)


def test_truth_is_where_the_points_are(scan5):
    s, t, P = scan5.spec, scan5.truth, scan5.points
    near = P[np.abs(P[:, 0] - t.dig_x_m) < 0.15]
    resid = near[:, 2] - pile_height(near[:, 0], near[:, 1], s)
    clean = near[np.abs(resid) < 0.1]  # the dust returns are in the air, not on the surface
    assert len(clean) > 0.9 * len(near)
    ground = clean[clean[:, 1] < t.toe_y_m - 0.3]
    assert np.median(np.abs(ground[:, 2] - ground_m(ground[:, 0], ground[:, 1], s))) < 0.03
    # mid-face: the height above the ground grows at the face angle from the toe
    run = t.crest_y_m - t.toe_y_m
    mid = clean[np.abs(clean[:, 1] - (t.toe_y_m + 0.5 * run)) < 0.05]
    slope_deg = np.degrees(np.arctan2(np.median(mid[:, 2]) - t.toe_z_m, np.median(mid[:, 1]) - t.toe_y_m))
    assert slope_deg == pytest.approx(t.face_deg, abs=6.0)
    assert t.crest_z_m == pytest.approx(s.crest_h_m + float(ground_m(t.dig_x_m, t.crest_y_m, s)))


def test_dust_returns_are_in_the_air_and_absent_without_dust():
    dusty = generate_scan(pile_spec(5, dust_fraction=0.02))
    clean = generate_scan(pile_spec(5, dust_fraction=0.0))

    def above(scan):
        return int(np.count_nonzero(scan.points[:, 2] - pile_height(scan.points[:, 0], scan.points[:, 1], scan.spec) > 0.08))

    assert dusty.dust_points > 0.01 * len(dusty.points)
    assert above(dusty) > 0.5 * dusty.dust_points
    assert clean.dust_points == 0 and above(clean) < 0.001 * len(clean.points)


@pytest.mark.parametrize("suffix", suffixes())
def test_every_readable_format_round_trips(tmp_path, scan5, suffix):
    path = write_scan(scan5, tmp_path / f"pile{suffix}")
    back = read_cloud(path)
    assert back.shape == scan5.points.shape
    assert np.max(np.abs(back - scan5.points)) < 1e-4


def test_unknown_suffix_is_refused(tmp_path, scan5):
    with pytest.raises(PileGenError, match=r"pile\.e57.*\.ply"):
        write_scan(scan5, tmp_path / "pile.e57")


def test_hil_pile_generate(tmp_path, capsys):
    out, truth = tmp_path / "p.xyz", tmp_path / "t.json"
    assert main(["pile", "generate", "--seed", "4", "--out", str(out), "--set", "face_deg=50",
                 "--truth", str(truth)]) == 0
    assert "face 50.0 deg" in capsys.readouterr().out
    ref = generate_scan(pile_spec(4, face_deg=50.0))
    assert np.max(np.abs(read_cloud(out) - ref.points)) < 1e-4
    doc = json.loads(truth.read_text())
    assert doc["truth"]["toe_y_m"] == ref.truth.toe_y_m and doc["spec"]["face_deg"] == 50.0
    assert main(["pile", "generate", "--seed", "4", "--out", str(out), "--set", "face_deg"]) == 2
    assert "NAME=NUMBER" in capsys.readouterr().err
