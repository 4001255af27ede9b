"""Real scans on piles the scan pipeline was not tuned on: the generator's corpus (planner.pile_gen)
written into a LiDAR's own frame, with its own dust, ground tilt, density and blind zones."""

from __future__ import annotations

import numpy as np
import pytest

from hil.rig import load_rig, parse_rig
from planner.cloud import crop
from planner.outliers import remove_outliers
from planner.params import LidarPose
from planner.pile_gen import generate_scan, pile_spec
from planner.plan import fit_points
from planner.pose import Pose
from planner.scans import Scan, check_dig, prepare

SEEDS = (5, 11)  # drawn, not chosen: whatever the generator makes of them


@pytest.fixture(scope="module")
def rig():
    return load_rig()


@pytest.fixture(scope="module", params=SEEDS)
def pile(request):
    return generate_scan(pile_spec(request.param))


def mast_of(scan, seed_offset=0) -> LidarPose:
    """The pose of the generator's lower scanner, mounted with the common flu axes, pitched down
    and a little rolled and turned (angles drawn from the pile's seed)."""
    rng = np.random.default_rng(100 + scan.spec.seed + seed_offset)
    return LidarPose(x_m=0.5, y_m=scan.spec.scanner_y_m, z_m=scan.spec.scanner_z_m, axes="flu",
                     roll_deg=float(rng.uniform(-5, 5)), pitch_deg=float(rng.uniform(-45, -20)),
                     yaw_deg=float(rng.uniform(-20, 20)))


def box(rig):
    return rig.surface.crop_x_m, rig.surface.crop_y_m, rig.surface.crop_z_m


def test_a_generated_pile_in_a_sensor_frame_comes_back_to_the_machine_frame(rig, pile):
    as_is = prepare([Scan("pile", pile.points, Pose.from_params(rig.lidar))], rig)
    mast = Pose.from_params(mast_of(pile))
    placed = prepare([Scan("mast", mast.inverse_apply(pile.points), mast)], rig)
    a, b = fit_points(as_is.points, rig), fit_points(placed.points, rig)
    assert b.r2 == pytest.approx(a.r2, abs=2e-4) and b.rmse_m == pytest.approx(a.rmse_m, abs=1e-3)
    x, y = np.meshgrid(np.linspace(-1.5, 3.5, 21), np.linspace(1.4, 4.0, 14))
    assert np.abs(a.surface(x, y) - b.surface(x, y)).max() < 0.01  # only the outlier sets differ
    assert not any("the ground" in w for w in placed.warnings)
    # the same scan placed 0.3 m too low is caught by the ground
    wrong = Pose.from_params(mast_of(pile).model_copy(update={"z_m": pile.spec.scanner_z_m - 0.3}))
    off = prepare([Scan("mast", mast.inverse_apply(pile.points), wrong)], parse_rig(
        "[scan]\noutlier_removal = false\n", "fast.toml"))
    assert any("the ground" in w for w in off.warnings), off.ground


def test_the_generators_dust_is_removed_and_its_pile_kept(rig, pile):
    P = crop(pile.points, *box(rig))
    above = P[:, 2] - pile.height_m(P[:, 0], P[:, 1])
    dust = above > 0.15  # a return this far above the true surface is in the air
    real = np.abs(above) < 0.05
    keep = remove_outliers(P, np.array([0.5, pile.spec.scanner_y_m, pile.spec.scanner_z_m]),
                           rig.scan.outlier_k, rig.scan.outlier_spacing_factor).keep
    assert dust.sum() == 0 or 1 - keep[dust].mean() >= 0.95, (dust.sum(), keep[dust].mean())
    assert 1 - keep[real].mean() <= 0.01


def test_halves_of_a_generated_pile_merge_into_the_whole(rig, pile):
    mast = Pose.from_params(mast_of(pile))
    other = Pose.from_params(mast_of(pile).model_copy(update={"yaw_deg": 35.0, "roll_deg": -4.0}))
    near = pile.points[:, 1] < pile.truth.toe_y_m  # the ground before the toe from one sensor
    whole = prepare([Scan("whole", mast.inverse_apply(pile.points), mast)], rig)
    merged = prepare([Scan("ground", mast.inverse_apply(pile.points[near]), mast),
                      Scan("face", other.inverse_apply(pile.points[~near]), other)], rig)
    assert len(merged.points) == len(whole.points) and merged.n_outliers == whole.n_outliers
    np.testing.assert_allclose(fit_points(merged.points, rig).surface.beta,
                               fit_points(whole.points, rig).surface.beta, atol=1e-6)


def test_an_occlusion_on_a_generated_face_is_reported_and_warned_along_the_dig(rig, pile):
    t = pile.truth
    y0, y1 = t.toe_y_m + 0.3, t.toe_y_m + 0.7  # on the face, in the dig plane
    P = pile.points
    patch = (np.abs(P[:, 0] - t.dig_x_m) < 0.25) & (P[:, 1] > y0) & (P[:, 1] < y1)
    pc = prepare([Scan("shadow", P[~patch], Pose.from_params(rig.lidar))], rig)
    inside = [h for h in pc.dig_holes if not h.at_edge]
    assert len(inside) == 1, [h.describe() for h in pc.coverage.holes]
    h = inside[0]
    c = rig.scan.hole_cell_m
    assert y0 - c <= h.y_m[0] <= y0 + c and y1 - c <= h.y_m[1] <= y1 + c
    assert any("in the dig strip" in w for w in pc.warnings)
    assert any("crosses a hole" in w for w in check_dig(pc, t.toe_y_m, (t.toe_y_m, t.toe_y_m + 1.2), rig))
    # without the patch: no hole inside the scan in the dig strip, no warning of one
    full = prepare([Scan("pile", P, Pose.from_params(rig.lidar))], rig)
    assert not [h for h in full.dig_holes if not h.at_edge]
    assert not any("in the dig strip" in w for w in full.warnings)


@pytest.mark.parametrize("suffix", [".las"])  # scaled integers, offsets: the least like the sensor frame
def test_hil_pile_generate_sensor_frame_plans_like_the_machine_frame(tmp_path, suffix, capsys):
    import json

    from hil.cli import main

    machine, sensor = tmp_path / f"m{suffix}", tmp_path / f"s{suffix}"
    assert main(["pile", "generate", "--seed", "7", "--out", str(machine)]) == 0
    assert main(["pile", "generate", "--seed", "7", "--out", str(sensor), "--sensor-frame"]) == 0
    assert (tmp_path / f"s{suffix}.pose.toml").is_file() and "pose in" in capsys.readouterr().out
    k6 = tmp_path / "k6.toml"
    k6.write_text("[surface]\nk_grid = [6]\n")
    docs = []
    for f in (machine, sensor):
        assert main(["surface", str(f), "--rig", str(k6), "--out", str(tmp_path / f.stem), "--no-figures"]) == 0
        docs.append(json.loads((tmp_path / f.stem / "surface.json").read_text()))
    (a,), (b,) = docs[0]["table"], docs[1]["table"]
    assert b["r2"] == pytest.approx(a["r2"], abs=2e-4) and b["rmse_m"] == pytest.approx(a["rmse_m"], abs=1e-3)
    assert docs[1]["scan"]["scans"][0]["pose"]["axes"] == "flu"
    assert docs[0]["scan"]["warnings"] == docs[1]["scan"]["warnings"] == []
