"""Real scans: a cloud in a sensor frame is planned in the machine frame, dust and rain returns are
removed, several scans merge into the whole, occlusion holes are reported with their extent, and
each wrong input is one error naming the file and the key."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.cli import main
from hil.rig import RigError, load_rig, parse_rig
from planner.cloud import CloudError, crop, load_sample_pile
from planner.outliers import remove_outliers
from planner.params import LidarPose
from planner.plan import fit_points, plan_dig
from planner.pose import AXES, Pose, PoseError, read_pose, rotation_matrix, sidecar_path
from planner.scans import Scan, ScanError, check_dig, prepare, prepare_files

# a LiDAR with the common x forward, y left, z up axes, on a mast beside the slew axis, looking
# down at the pile and a little to the side: the pose the sensor-frame scans are written with
MAST = dict(x_m=0.5, y_m=0.3, z_m=2.2, axes="flu", roll_deg=2.0, pitch_deg=-25.0, yaw_deg=-5.0)
# the sample pile's two scanners (planner/sample_pile.py): where dust returns come from
SCANNERS_M = np.array([[0.5, 0.3, 2.2], [0.5, 0.3, 2.7]])


@pytest.fixture(scope="module")
def rig():
    return load_rig()


@pytest.fixture(scope="module")
def pile():
    return load_sample_pile().astype(float)


@pytest.fixture(scope="module")
def reference(rig, pile):
    """The sample pile planned as it is (machine frame): fit and PTP plan."""
    pc = prepare([Scan("pile", pile, Pose.from_params(rig.lidar))], rig)
    fit = fit_points(pc.points, rig)
    return pc, fit, plan_dig(fit.surface, rig)


def write_npy(path, points):
    np.save(path, np.asarray(points, dtype=float))
    return path


def write_pose(scan_path, **keys):
    body = "\n".join(f"{k} = {json.dumps(v)}" for k, v in keys.items())
    sidecar_path(scan_path).write_text(f"[lidar]\n{body}\n")


def rig_with(text: str):
    return parse_rig(text, "test-rig.toml")


# --- the pose ----------------------------------------------------------------------------------


def test_angles_mean_what_the_docs_say():
    fwd, up, right = np.array([0, 1, 0]), np.array([0, 0, 1]), np.array([1, 0, 0])
    np.testing.assert_allclose(rotation_matrix(0, -30, 0) @ fwd, [0, np.cos(np.pi / 6), -0.5], atol=1e-12)
    np.testing.assert_allclose(rotation_matrix(0, 0, 90) @ fwd, -right, atol=1e-12)  # yaw left
    assert (rotation_matrix(10, 0, 0) @ up)[0] > 0  # roll: the top leans right, right side down
    np.testing.assert_allclose(AXES["flu"] @ [1, 0, 0], fwd)  # flu: sensor x is forward
    np.testing.assert_allclose(AXES["flu"] @ [0, 1, 0], -right)  # and sensor y left
    R = rotation_matrix(7, -25, 40)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    p = Pose.from_params(LidarPose(**MAST))
    pts = np.random.default_rng(0).normal(size=(50, 3))
    np.testing.assert_allclose(p.apply(p.inverse_apply(pts)), pts, atol=1e-12)
    assert Pose.from_params(LidarPose()).is_identity and not p.is_identity


def test_sensor_frame_scan_is_planned_like_the_machine_frame_pile(tmp_path, rig, reference):
    pc0, fit0, plan0 = reference
    mast = Pose.from_params(LidarPose(**MAST))
    scan = write_npy(tmp_path / "mast.npy", mast.inverse_apply(load_sample_pile().astype(float)))
    # taken as if it were in the machine frame, the scan is flagged: its ground is not at z = 0
    # and the dig strip is mostly empty
    raw = prepare_files([scan], rig)
    assert any("the ground" in w for w in raw.warnings) and raw.dig_holes
    lidar = rig_with("[lidar]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in MAST.items()))
    pc = prepare_files([scan], lidar)
    fit = fit_points(pc.points, lidar)
    plan = plan_dig(fit.surface, lidar)
    assert len(pc.points) == pytest.approx(len(pc0.points), abs=20)
    assert fit.r2 == pytest.approx(fit0.r2, abs=1e-4)
    assert fit.rmse_m == pytest.approx(fit0.rmse_m, abs=1e-4)
    assert plan.start.toe_y_m == pytest.approx(plan0.start.toe_y_m, abs=0.005)
    assert plan.J == pytest.approx(plan0.J, abs=0.01) and plan.feasible
    assert not pc.warnings
    assert pc.scans[0].pose.to_dict()["axes"] == "flu"


@pytest.fixture(scope="module")
def mast_scan(pile):
    """The sample pile as the mast LiDAR sees it, in its own frame."""
    return Pose.from_params(LidarPose(**MAST)).inverse_apply(pile)


@pytest.mark.parametrize("key, error", [("z_m", 0.25), ("z_m", -0.25), ("pitch_deg", 6.0), ("roll_deg", 6.0),
                                        ("roll_deg", -6.0), (None, 0.0)])
def test_a_wrong_pose_is_flagged_by_the_ground(mast_scan, key, error):
    fast = rig_with("[scan]\noutlier_removal = false\n")  # the ground check does not need it
    keys = dict(MAST) if key is None else {**MAST, key: MAST[key] + error}
    pc = prepare([Scan("mast", mast_scan, Pose.from_params(LidarPose(**keys)))], fast)
    flagged = any("the ground" in w and "check the LiDAR pose" in w for w in pc.warnings)
    assert flagged == (key is not None), pc.ground  # the right pose (None) is not flagged


# --- outliers ----------------------------------------------------------------------------------


def dusty(points, n_dust=3000, n_rain=1000, seed=1):
    """Dust returns on the rays of the pile's two scanners, short of the surface, and rain drops
    in the air above it (at least 0.15 m above the pile)."""
    from planner.sample_pile import pile_height

    rng = np.random.default_rng(seed)
    hit = points[rng.choice(len(points), n_dust, replace=False)]
    o = SCANNERS_M[rng.integers(0, 2, n_dust)]
    dust = o + rng.uniform(0.1, 0.9, (n_dust, 1)) * (hit - o)
    rain = rng.uniform([-2.0, 1.2, 0.0], [4.0, 4.2, 3.0], (4 * n_rain, 3))
    rain = rain[rain[:, 2] > pile_height(rain[:, 0], rain[:, 1]) + 0.15][:n_rain]
    box = (dust[:, 1] >= 1.2) & (dust[:, 2] >= 0.0)  # inside the rig's crop box, as the points are
    return np.vstack([points, dust[box], rain]), len(points)


def test_dust_and_rain_are_removed_and_the_pile_kept(rig, pile):
    P, n_real = dusty(crop(pile, rig.surface.crop_x_m, rig.surface.crop_y_m, rig.surface.crop_z_m))
    res = remove_outliers(P, SCANNERS_M[0], rig.scan.outlier_k, rig.scan.outlier_spacing_factor)
    real_lost = 1 - res.keep[:n_real].mean()
    junk_removed = 1 - res.keep[n_real:].mean()
    assert junk_removed >= 0.95 and real_lost <= 0.01, (junk_removed, real_lost)
    # the rule keeps a boulder: a dense patch of real returns standing out of the face
    rng = np.random.default_rng(4)
    d = rng.normal(size=(4000, 3))
    cap = np.array([1.0, 2.4, 0.9]) + 0.25 * d / np.linalg.norm(d, axis=1, keepdims=True)
    Q = np.vstack([P[:n_real], cap[cap[:, 1] < 2.4]])  # the half facing the machine
    res2 = remove_outliers(Q, SCANNERS_M[0], rig.scan.outlier_k, rig.scan.outlier_spacing_factor)
    assert res2.keep[n_real:].mean() >= 0.99


def test_the_classic_mean_plus_sigma_rule_loses_real_points_this_rule_keeps(rig, pile):
    """Why the range-normalised rule: the classic one (mean + 2 std of the mean neighbour
    distance) drops its statistical tail of a clean cloud."""
    from scipy.spatial import cKDTree

    P = crop(pile, rig.surface.crop_x_m, rig.surface.crop_y_m, rig.surface.crop_z_m)
    d, _ = cKDTree(P).query(P, k=9)
    m = d[:, 1:].mean(axis=1)
    classic_lost = np.mean(m > m.mean() + 2 * m.std())
    ours_lost = remove_outliers(P, SCANNERS_M[0]).removed / len(P)
    assert classic_lost > 0.01 and ours_lost < 0.001, (classic_lost, ours_lost)


def test_outlier_counts_are_reported_and_removal_can_be_switched_off(tmp_path, rig, pile, capsys):
    P, n_real = dusty(crop(pile, rig.surface.crop_x_m, rig.surface.crop_y_m, rig.surface.crop_z_m))
    f = write_npy(tmp_path / "dusty.npy", P)
    one_k = tmp_path / "k6.toml"
    one_k.write_text("[surface]\nk_grid = [6]\n")
    assert main(["surface", str(f), "--rig", str(one_k), "--out", str(tmp_path / "s"), "--no-figures"]) == 0
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "s" / "surface.json").read_text())
    removed = doc["scan"]["n_outliers"]
    n_junk = len(P) - n_real
    assert 0.95 * n_junk <= removed <= n_junk + 0.01 * n_real
    assert f"{removed} outliers removed" in out
    assert doc["scan"]["n_points"] == len(P) - removed == doc["n_points"]
    off = tmp_path / "off.toml"
    off.write_text("[surface]\nk_grid = [6]\n[scan]\noutlier_removal = false\n")
    assert main(["surface", str(f), "--rig", str(off), "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    assert json.loads((tmp_path / "o" / "surface.json").read_text())["scan"]["n_outliers"] == 0


def test_a_tiny_cloud_is_kept_whole():
    P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)
    assert remove_outliers(P, np.zeros(3), k=8).keep.all()


# --- several scans -----------------------------------------------------------------------------


def test_two_half_scans_in_their_own_frames_merge_into_the_whole(tmp_path, rig, pile):
    # two LiDARs on the same mast, one turned left and one right, each seeing half of the pile
    left = dict(MAST, yaw_deg=25.0)
    right = dict(MAST, yaw_deg=-30.0, roll_deg=-3.0)
    whole_pose = Pose.from_params(LidarPose(**MAST))
    half = pile[:, 0] < 1.0
    files = []
    for name, keys, part in (("left", left, pile[half]), ("right", right, pile[~half])):
        f = write_npy(tmp_path / f"{name}.npy", Pose.from_params(LidarPose(**keys)).inverse_apply(part))
        write_pose(f, **keys)
        files.append(f)
    whole = write_npy(tmp_path / "whole.npy", whole_pose.inverse_apply(pile))
    write_pose(whole, **MAST)
    merged, one = prepare_files(files, rig), prepare_files([whole], rig)
    assert [s.n_raw for s in merged.scans] == [int(half.sum()), int((~half).sum())]
    assert merged.n_outliers == one.n_outliers and len(merged.points) == len(one.points)
    a = fit_points(merged.points, rig)
    b = fit_points(one.points, rig)
    np.testing.assert_allclose(a.surface.beta, b.surface.beta, atol=1e-7)
    # the CLI takes both, prints each and the merge, and plan.json lists them
    assert main(["plan", *map(str, files), "--out", str(tmp_path / "p"), "--no-figures"]) == 0
    doc = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert [s["source"] for s in doc["scan"]["scans"]] == [str(f) for f in files]
    assert doc["scan"]["scans"][0]["pose"]["yaw_deg"] == 25.0
    # one half alone is not the whole: it leaves the right side of the dig strip empty
    alone = prepare_files(files[:1], rig)
    assert alone.dig_holes and alone.dig_holes[0].x_m[0] >= 0.95


def test_a_scenario_merges_its_cloud_list(tmp_path, rig, pile):
    from hil.scenario import load_scenario
    from hil.session import make_plan

    half = pile[:, 1] < 2.6
    write_npy(tmp_path / "near.npy", pile[half])
    write_npy(tmp_path / "far.npy", pile[~half])
    f = tmp_path / "dig.toml"
    f.write_text('[scenario]\ncloud = ["near.npy", "far.npy"]\n')
    sc = load_scenario(f)
    assert sc.clouds == (tmp_path / "near.npy", tmp_path / "far.npy")
    planned = make_plan(sc, tmp_path / "run")
    doc = json.loads(planned.plan_json.read_text())
    assert [s["n_points_raw"] for s in doc["scan"]["scans"]] == [int(half.sum()), int((~half).sum())]
    assert doc["feasible"]


# --- holes -------------------------------------------------------------------------------------


def test_no_hole_in_the_sample_pile(reference):
    pc, _, _ = reference
    assert pc.coverage.holes == () and pc.dig_holes == () and not pc.warnings


def test_an_occluded_patch_is_reported_with_its_extent(tmp_path, rig, pile, capsys):
    # the shadow of a boulder on the face, inside the dig strip, above the start of the dig
    patch = (pile[:, 0] > 0.80) & (pile[:, 0] < 1.25) & (pile[:, 1] > 2.40) & (pile[:, 1] < 2.75)
    f = write_npy(tmp_path / "shadow.npy", pile[~patch])
    pc = prepare_files([f], rig)
    assert len(pc.coverage.holes) == 1
    h = pc.coverage.holes[0]
    c = rig.scan.hole_cell_m
    assert 0.80 - c <= h.x_m[0] <= 0.80 + c and 1.25 - c <= h.x_m[1] <= 1.25 + c
    assert 2.40 - c <= h.y_m[0] <= 2.40 + c and 2.75 - c <= h.y_m[1] <= 2.75 + c
    assert not h.at_edge and h in pc.dig_holes
    assert any("in the dig strip" in w and "x [0.8" in w for w in pc.warnings)
    from planner.surface_figures import fig_coverage

    assert fig_coverage(pc, tmp_path / "coverage.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plan", str(f), "--out", str(tmp_path / "p"), "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "warning:" in out and "crosses a hole" in out
    doc = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert doc["scan"]["dig_strip"]["holes"][0]["y_m"] == list(h.y_m)
    assert any("crosses a hole" in w for w in doc["scan"]["dig_warnings"])
    # a patch too small to be a hole (a few cells of sparse returns) is not reported
    tiny = (pile[:, 0] > 0.9) & (pile[:, 0] < 1.0) & (pile[:, 1] > 2.5) & (pile[:, 1] < 2.6)
    assert prepare([Scan("tiny", pile[~tiny], Pose.from_params(rig.lidar))], rig).coverage.holes == ()


def test_a_hole_where_the_dig_starts_is_an_error_or_a_warning(tmp_path, rig, pile, reference):
    toe = reference[2].start.y_m
    patch = (np.abs(pile[:, 0] - 1.0) < 0.3) & (np.abs(pile[:, 1] - toe) < 0.2)
    f = write_npy(tmp_path / "toe.npy", pile[~patch])
    pc = prepare_files([f], rig)
    with pytest.raises(ScanError, match=r"toe.npy: the dig starts at y = .* inside a hole .*hole_at_start"):
        check_dig(pc, toe, (toe, toe + 1.0), rig)
    assert main(["plan", str(f), "--out", str(tmp_path / "p"), "--no-figures"]) == 2
    assert not (tmp_path / "p" / "plan.json").exists()
    warn = rig_with('[scan]\nhole_at_start = "warn"\n')
    msgs = check_dig(prepare_files([f], warn), toe, (toe, toe + 1.0), warn)
    assert any("the toe is not observed" in m for m in msgs)
    # the same check on the whole pile passes: the toe is observed there
    assert check_dig(reference[0], toe, (toe, toe + 1.0), rig) == []


# --- errors ------------------------------------------------------------------------------------


@pytest.mark.parametrize("text, expected", [
    ("[lidar]\nroll_deg = nan\n", "lidar.roll_deg: Input should be a finite number"),
    ("[lidar]\npitch_deg = 400.0\n", "lidar.pitch_deg: Input should be less than or equal to 360"),
    ("[lidar]\nyaw = 3.0\n", "lidar.yaw: unknown key"),
    ('[lidar]\naxes = "enu"\n', "lidar.axes: Input should be 'rfu' or 'flu'"),
    ('[lidar]\nz_m = "high"\n', "lidar.z_m: Input should be a valid number"),
    ("[pose]\nz_m = 2.0\n", "pose: unknown key"),
    ("x_m = 1.0\n", "x_m: unknown key"),
    ("", "lidar: missing table"),
    ("[lidar\n", "not valid TOML"),
])
def test_a_bad_pose_file_is_one_error_naming_file_and_key(tmp_path, text, expected, capsys):
    scan = write_npy(tmp_path / "scan.npy", np.zeros((20, 3)))
    sidecar_path(scan).write_text(text)
    with pytest.raises(PoseError) as e:
        read_pose(sidecar_path(scan))
    assert str(e.value).startswith(f"{sidecar_path(scan)}: ") and expected in str(e.value)
    assert "\n" not in str(e.value)
    assert main(["plan", str(scan), "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1


@pytest.mark.parametrize("text, key", [
    ("[lidar]\nroll_deg = inf\n", "lidar.roll_deg"),
    ("[lidar]\nspin_deg = 1.0\n", "lidar.spin_deg: unknown key"),
    ("[scan]\noutlier_k = 1\n", "scan.outlier_k"),
    ("[scan]\noutlier_spacing_factor = 0.5\n", "scan.outlier_spacing_factor"),
    ("[scan]\nhole_cell_m = 0.0\n", "scan.hole_cell_m"),
    ('[scan]\nhole_at_start = "ignore"\n', "scan.hole_at_start"),
])
def test_bad_rig_keys_name_the_key(text, key):
    with pytest.raises(RigError, match=key.replace(".", r"\.")):
        rig_with(text)


def test_nothing_left_after_cleaning_names_the_scans(tmp_path, rig):
    scan = write_npy(tmp_path / "few.npy", [[1.0, 2.0, 0.0]] * 5)
    with pytest.raises(ScanError, match=r"few.npy: 5 point\(s\) left after outlier removal"):
        prepare_files([scan], rig)


def test_a_scan_placed_out_of_the_crop_box_names_the_scan_and_its_pose(tmp_path, rig, pile):
    scan = write_npy(tmp_path / "far.npy", pile[::100])
    write_pose(scan, y_m=20.0)  # a pose 20 m off: nothing lands in the box
    with pytest.raises(CloudError, match=r"far.npy placed by the pose from .*far.npy.pose.toml: no point "
                                         r"inside the crop box"):
        prepare_files([scan], rig)
    sidecar_path(scan).unlink()  # without the sidecar the same points are in the box
    assert len(prepare_files([scan], rig).points) > 1000


def test_a_written_pose_file_reads_back(tmp_path):
    from planner.pose import write_pose

    f = write_pose(LidarPose(**MAST), tmp_path / "scan.ply.pose.toml")
    back = read_pose(f)
    assert back.to_dict() == {**MAST, "from": str(f)}
    np.testing.assert_allclose(back.rotation, Pose.from_params(LidarPose(**MAST)).rotation)
