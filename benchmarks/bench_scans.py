"""Real scans (`planner.scans`): outlier removal on 1M points (time, dust removed, real returns
lost, against the classic mean + n sigma rule), the whole preparation of the sample pile step by
step, whether merging overlapping scans biases the fit (double density), and what a wrong LiDAR
pose does to the plan."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from hil.rig import load_rig, parse_rig
from planner import sample_pile as sp
from planner.cloud import crop, load_sample_pile
from planner.holes import find_holes
from planner.outliers import remove_outliers, spacing_statistic
from planner.params import LidarPose
from planner.plan import fit_points, plan_dig, prepare_pile
from planner.pose import Pose
from planner.prs import fit_surface
from planner.scans import Scan, dig_strip, ground_plane, prepare

MAST = dict(x_m=0.5, y_m=0.3, z_m=2.2, axes="flu", roll_deg=2.0, pitch_deg=-25.0, yaw_deg=-5.0)


def _median(f, n):
    ts, out = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def _dense_scan(quick: bool):
    """The sample pile cast with a finer angular grid (0.05 x 0.1 deg): ~1M returns in the crop
    box. Cast in azimuth slices, so the ray marcher's arrays stay a few hundred MB."""
    base = sp.ScanParams()
    fine = tuple(replace(s, vertical_res_deg=0.05, horizontal_res_deg=0.1) for s in base.scanners)
    params = replace(base, scanners=fine, keep_fraction=0.15 if quick else 0.75)
    parts = []
    for i, s in enumerate(fine):
        lo, hi = s.azimuth_deg
        edges = np.linspace(lo, hi, 9)
        for j in range(8):
            # slices share no ray: each ends a step short of the next one's start
            sub = replace(s, azimuth_deg=(float(edges[j]), float(edges[j + 1] - (j < 7) * s.horizontal_res_deg)))
            parts.append(sp.generate(scan=replace(params, scanners=(sub,), seed=base.seed + 16 * i + j)))
    return np.concatenate(parts).astype(float), params


def _with_dust(P, scanners, fraction, seed=1):
    rng = np.random.default_rng(seed)
    n = int(fraction * len(P))
    hit = P[rng.choice(len(P), n, replace=False)]
    o = np.array([[s.x_m, s.y_m, s.z_m] for s in scanners])[rng.integers(0, len(scanners), n)]
    dust = o + rng.uniform(0.1, 0.9, (n, 1)) * (hit - o)
    return np.vstack([P, dust]), len(P)


def _rules(P, o, k, fac) -> list[tuple[str, np.ndarray]]:
    """Which points each rule drops: this module's and the classic one, same k-NN distances."""
    d, _ = cKDTree(P, balanced_tree=False, compact_nodes=False).query(P, k=k + 1, workers=-1)
    m = d[:, 1:].mean(axis=1)
    s = spacing_statistic(P, o, k, workers=-1)
    return [
        (f"this rule: log(d/r) > median + log({fac:g})", s > np.median(s) + np.log(fac)),
        ("this rule, factor 2", s > np.median(s) + np.log(2.0)),
        ("this rule, factor 5", s > np.median(s) + np.log(5.0)),
        ("classic: d > mean + 1 std", m > m.mean() + m.std()),
        ("classic: d > mean + 2 std", m > m.mean() + 2 * m.std()),
        ("classic: d > mean + 3 std", m > m.mean() + 3 * m.std()),
    ]


def _rule_rows(P, n_real, o, k, fac) -> list[str]:
    """Per rule: dust removed and real returns lost with the dust, and lost on the clean scan."""
    dusty = _rules(P, o, k, fac)
    clean = _rules(P[:n_real], o, k, fac)
    return [f"| {name} | {out[n_real:].mean():.1%} | {out[:n_real].mean():.3%} | {c.mean():.3%} |"
            for (name, out), (_, c) in zip(dusty, clean)]


def _outliers(rig, quick) -> list[str]:
    reps = 1 if quick else 2
    P0, params = _dense_scan(quick)
    box = (rig.surface.crop_x_m, rig.surface.crop_y_m, rig.surface.crop_z_m)
    P0 = crop(P0, *box)
    P, n_real = _with_dust(P0, params.scanners, 0.01)
    P = crop(P, *box)  # dust that fell outside the box is cropped away like the rest
    o = np.zeros(3)  # the rig's default pose: the sensor origin is taken at the machine's
    k, fac = rig.scan.outlier_k, rig.scan.outlier_spacing_factor
    t1, res = _median(lambda: remove_outliers(P, o, k, fac, workers=1), reps)
    t2, _ = _median(lambda: remove_outliers(P, o, k, fac, workers=-1), reps)
    tb, _ = _median(lambda: cKDTree(P, balanced_tree=False, compact_nodes=False), reps)
    lost = 1 - res.keep[:n_real].mean()
    caught = 1 - res.keep[n_real:].mean()
    rows = _rule_rows(P, n_real, o, k, fac)
    small = crop(load_sample_pile().astype(float), *box)
    Q, n_small = _with_dust(small, sp.ScanParams().scanners, 0.03, seed=2)
    Q = crop(Q, *box)
    rows_small = _rule_rows(Q, n_small, o, k, fac)
    return [
        "### Outlier removal on 1M points",
        "",
        f"The sample pile cast with a 0.05° × 0.1° grid (4× the bundled scan's), cropped: "
        f"{n_real:,} surface returns, plus {len(P) - n_real:,} dust returns (1 %) on the scanners' rays "
        f"at 10-90 % of the range; k = {k}, sensor origin at the machine's (the rig's default pose). "
        f"Median of {reps} run(s):",
        "",
        "| | time |",
        "|---|---:|",
        f"| remove_outliers, 1 worker (the default) | {t1:.2f} s |",
        f"| remove_outliers, all {2} cores (workers=-1) | {t2:.2f} s |",
        f"| of which building the cKDTree | {tb:.2f} s |",
        "",
        f"Removed: {caught:.1%} of the dust, {lost:.3%} of the surface returns.",
        "",
        "| rule (same k-NN distances), 1M-point scan | dust removed | surface returns lost | lost without dust |",
        "|---|---:|---:|---:|",
        *rows,
        "",
        f"The same rules on the bundled sample pile (cropped, {n_small:,} returns) with 3 % dust "
        f"({len(Q) - n_small:,} returns in the box):",
        "",
        "| rule (same k-NN distances), bundled pile | dust removed | surface returns lost | lost without dust |",
        "|---|---:|---:|---:|",
        *rows_small,
        "",
        "The classic rule's threshold is a quantile of the scan at hand: the dust itself widens std "
        "and so sets where the cut falls, and on a clean scan mean + 1-2 std still cuts into the "
        "real returns' tail. The range-normalised rule's threshold is the typical angular spacing "
        "times a fixed factor, whatever the amount of dust.",
        "",
    ]


def _pipeline(rig, quick) -> list[str]:
    reps = 3 if quick else 5
    P = load_sample_pile().astype(float)
    pose = Pose.from_params(rig.lidar)
    mast = Pose.from_params(LidarPose(**MAST))
    S = mast.inverse_apply(P)
    box = (rig.surface.crop_x_m, rig.surface.crop_y_m, rig.surface.crop_z_m)
    t_tr, Q = _median(lambda: mast.apply(S), reps)
    t_crop, C = _median(lambda: crop(Q, *box), reps)
    t_out, res = _median(lambda: remove_outliers(C, mast.origin_m, rig.scan.outlier_k,
                                                 rig.scan.outlier_spacing_factor), reps)
    dx, dy = dig_strip(rig)
    t_holes, _ = _median(lambda: find_holes(C, box[0], box[1], rig.scan.hole_cell_m,
                                            rig.scan.hole_min_area_m2), reps)
    t_ground, _ = _median(lambda: ground_plane(C, rig.scan.hole_cell_m, rig.dig.plane_x_m, 2.46), reps)
    t_all, pc = _median(lambda: prepare([Scan("mast", S, mast)], rig), reps)
    t_id, _ = _median(lambda: prepare([Scan("pile", P, pose)], rig), reps)
    return [
        "### Preparing the sample pile (171,267 points, 122,690 in the crop box)",
        "",
        f"Median of {reps} runs; the scan is the sample pile written into the frame of a LiDAR at "
        f"(0.5, 0.3, 2.2) m, axes flu, roll 2°, pitch −25°, yaw −5° and placed back by that pose.",
        "",
        "| step | time |",
        "|---|---:|",
        f"| pose: sensor -> machine frame | {1e3 * t_tr:.1f} ms |",
        f"| crop | {1e3 * t_crop:.1f} ms |",
        f"| outlier removal ({res.removed} removed) | {1e3 * t_out:.1f} ms |",
        f"| occupancy grid and holes | {1e3 * t_holes:.1f} ms |",
        f"| ground plane | {1e3 * t_ground:.1f} ms |",
        f"| `prepare` in all | {1e3 * t_all:.1f} ms |",
        f"| `prepare`, machine-frame pile (identity pose) | {1e3 * t_id:.1f} ms |",
        "",
        f"Outliers removed on the clean pile: {pc.n_outliers} with the true sensor origin; with the "
        f"identity pose (origin at the slew axis, 2.2 m below the real sensors) "
        f"{prepare([Scan('pile', P, pose)], rig).n_outliers}.",
        "",
    ]


def _merge(rig, quick) -> list[str]:
    """Does a doubled overlap bias the fit? Fit against the true surface, on the cells both
    arrangements cover."""
    S = sp.ScanParams()
    lower = sp.generate(scan=replace(S, scanners=S.scanners[:1])).astype(float)
    upper = sp.generate(scan=replace(S, scanners=S.scanners[1:], seed=5)).astype(float)
    upper2 = sp.generate(scan=replace(S, scanners=S.scanners[1:], seed=9)).astype(float)
    box = (rig.surface.crop_x_m, rig.surface.crop_y_m, rig.surface.crop_z_m)
    base = crop(np.vstack([lower, upper]), *box)
    cov = find_holes(base, box[0], box[1], 0.1, 0.0)
    ii, jj = np.nonzero(cov.occupied)
    gx, gy = box[0][0] + (ii + 0.5) * 0.1, box[1][0] + (jj + 0.5) * 0.1
    truth = sp.pile_height(gx, gy)
    x0 = rig.dig.plane_x_m
    ys = np.linspace(1.3, 3.7, 241)
    tsec = sp.pile_height(np.full_like(ys, x0), ys)
    # overlap band: cells both scanners cover
    cl = find_holes(crop(lower, *box), box[0], box[1], 0.1, 0.0).occupied
    cu = find_holes(crop(upper, *box), box[0], box[1], 0.1, 0.0).occupied
    both = cl & cu
    rows = []
    for name, P in (("lower + upper (two scans, the sample pile's set-up)", base),
                    ("lower + upper + a second upper scan (overlap band at double density)",
                     crop(np.vstack([lower, upper, upper2]), *box)),
                    ("lower + upper, thinned to one point per 2 cm voxel (uniform density)",
                     _thin(base, 0.02))):
        f = fit_surface(P, rig.surface.default_k)
        e = f.surface(gx, gy) - truth
        ob = both[ii, jj]
        es = f.surface(np.full_like(ys, x0), ys) - tsec
        rows.append(f"| {name} | {len(P):,} | {1e3 * np.sqrt(np.mean(e ** 2)):.1f} | "
                    f"{1e3 * np.sqrt(np.mean(e[ob] ** 2)):.1f} | {1e3 * np.sqrt(np.mean(e[~ob] ** 2)):.1f} | "
                    f"{1e3 * np.sqrt(np.mean(es ** 2)):.1f} |")
    return [
        "### Merging overlapping scans: does double density bias the fit?",
        "",
        f"The sample pile's two scanners cast separately (lower: {len(crop(lower, *box)):,} points in "
        f"the crop box, upper: {len(crop(upper, *box)):,}; they overlap on {both.sum()} of "
        f"{cov.occupied.sum()} covered 0.1 m cells). k = {rig.surface.default_k} fit against the true "
        f"height field at the centres of the covered cells, and along the dig plane x = {x0:g} m "
        f"(y 1.3-3.7 m). RMSE in mm:",
        "",
        "| cloud | points | all cells | overlap cells | other cells | dig-plane section |",
        "|---|---:|---:|---:|---:|---:|",
        *rows,
        "",
        "Doubling the overlap's density changes the fit by a few millimetres, less than the density "
        "fall-off with range within one scan does (the uniform-density row); merging concatenates the "
        "scans without reweighting.",
        "",
    ]


def _thin(P, cell):
    key = np.floor(P / cell).astype(np.int64)
    _, i = np.unique(key, axis=0, return_index=True)
    return P[np.sort(i)]


def _pose_errors(rig) -> list[str]:
    P = load_sample_pile().astype(float)
    S = Pose.from_params(LidarPose(**MAST)).inverse_apply(P)
    fast = parse_rig("[scan]\noutlier_removal = false\n", "bench")
    rows = []
    for key, d in ((None, 0.0), ("z_m", 0.1), ("z_m", 0.25), ("pitch_deg", 2.0), ("pitch_deg", -2.0),
                   ("pitch_deg", 6.0), ("roll_deg", 3.0), ("roll_deg", 6.0), ("yaw_deg", 5.0),
                   ("y_m", 0.2), ("x_m", 0.3)):
        keys = dict(MAST) if key is None else {**MAST, key: MAST[key] + d}
        pc = prepare([Scan("s", S, Pose.from_params(LidarPose(**keys)))], fast)
        fit = fit_points(pc.points, fast)
        try:  # as `hil plan` does: the toe from the placed points, the machine box, the multi-start
            plan = plan_dig(prepare_pile(pc.points, fast), fast, check=False)
            toe, J = f"{plan.start.toe_y_m:.3f}", f"{plan.J:.4f}{'' if plan.feasible else ' (infeasible)'}"
        except Exception as exc:  # a pose so wrong that no toe is found
            toe, J = "-", type(exc).__name__
        flagged = "yes" if any("the ground" in w for w in pc.warnings) else "no"
        g = pc.ground
        rows.append(f"| {'true pose' if key is None else f'{key} {d:+g}'} | {fit.r2:.4f} | "
                    f"{1e3 * fit.rmse_m:.1f} | {toe} | {J} | {g['z_m']:+.3f} | {g['tilt_deg']:.1f} | {flagged} |")
    return [
        "### A wrong LiDAR pose",
        "",
        "The sample pile written into the mast LiDAR's frame, placed back with the pose off by the "
        "given amount (k = 6, PTP, default rig). The ground check (a plane through the lowest point of "
        "each cell) flags a ground more than 0.15 m off z = 0 or tilted more than 5°:",
        "",
        "| pose error | R² | RMSE mm | toe y m | J | ground z m | ground tilt ° | flagged |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        *rows,
        "",
        "The fit's R² and RMSE hardly see a pose error (the polynomial fits a tilted pile as well); the "
        "toe and J do. Height errors ≥ 0.15 m and tilts beyond ~4° are flagged; yaw and horizontal "
        "offsets cannot be seen from the cloud alone.",
        "",
    ]


def run(quick: bool = False) -> str:
    import os

    rig = load_rig()
    load = os.getloadavg()[0]
    lines = ["## Real scans (`planner.scans`: pose, outliers, merge, holes)", "",
             f"Load average at the start: {load:.1f} on {os.cpu_count()} cores (times scale with it).", ""]
    lines += _outliers(rig, quick)
    lines += _pipeline(rig, quick)
    lines += _merge(rig, quick)
    lines += _pose_errors(rig)
    return "\n".join(lines)
