"""Boulders where the scan shows them, for the machine plant.

The PRS surface (Eq. 2) the plant digs is smooth: it fits the pile's shape and averages a
boulder's bump away. The scan itself still shows it. `boulders_from_scan` takes the points of
the scan within half a dipper width of the dig plane that stand more than
`[plant] boulder_scan_height_m` above a local parabola in y fitted to the scan over
`boulder_scan_window_m` (the PRS surface misses the toe and the crest by more than a bump's
height, so it cannot be the reference; dust is dropped first), groups them along y (a gap wider than a
boulder's radius starts a new group) and puts one boulder per group: at the group's highest
point, one boulder radius below it (the rock under the bump). The plant takes up to
`fmu.variables.MAX_SCAN_BOULDERS` of them, the highest first (`ShovelPlant(boulders_yz=...)`).

Measured on generated piles (planner.pile_gen) with one planted boulder (0.25 m high, radius
0.15 m) on the face: found every time within 0.06 m; on the same piles without it, one false
boulder at the rounding of the toe or the crest on two of three piles. `hil run`/`hil demo` do
not pass the scan to the plant yet: the plant gets these only through `ShovelPlant`.
"""

from __future__ import annotations

import numpy as np

from fmu.variables import MAX_SCAN_BOULDERS


def boulders_from_scan(points: np.ndarray, rig) -> list[tuple[float, float]]:
    """Boulder centres (y, z) in m in the dig plane x = rig.dig.plane_x_m, highest bump first.

    `points` is the scan (N, 3: x, y, z in the machine frame). Returns [] when
    `[plant] boulders_from_scan` is false."""
    pl = rig.plant
    if not pl.boulders_from_scan:
        return []
    pts = np.asarray(points, dtype=float)
    band = np.abs(pts[:, 0] - rig.dig.plane_x_m) <= 0.5 * rig.material.dipper_width_m
    pts = pts[band]
    if not len(pts):
        return []
    # The reference is the scan itself, locally: the PRS fit misses the toe and the crest by
    # more than a bump's height. First the running median along y drops dust (returns hanging
    # more than 0.4 m above it; a bump is lower), then a least-squares parabola in y over the
    # window follows the crest's and toe's curvature, which a median would take for bumps.
    pts = pts[np.argsort(pts[:, 1])]
    half = 0.5 * pl.boulder_scan_window_m
    lo, hi = _windows(pts[:, 1], half)
    med = np.array([np.median(pts[a:b, 2]) for a, b in zip(lo, hi)])
    pts = pts[pts[:, 2] - med < 0.4]
    y_all, z_all = pts[:, 1], pts[:, 2]
    lo, hi = _windows(y_all, half)
    above = z_all - _local_parabola(y_all, z_all, lo, hi)
    hit = above > pl.boulder_scan_height_m
    y, z, a = y_all[hit], z_all[hit], above[hit]
    if not len(y):
        return []
    groups = np.split(np.arange(len(y)), np.flatnonzero(np.diff(y) > pl.boulder_radius_m) + 1)
    found = []
    for g in groups:
        if len(g) < 8:
            continue
        top = g[np.argmax(a[g])]
        found.append((float(a[top]), float(y[top]), float(z[top] - pl.boulder_radius_m)))
    found.sort(reverse=True)
    return [(y_, z_) for _a, y_, z_ in found[:MAX_SCAN_BOULDERS]]


def _windows(y_sorted: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    return np.searchsorted(y_sorted, y_sorted - half), np.searchsorted(y_sorted, y_sorted + half)


def _local_parabola(y: np.ndarray, z: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """At each y_i, the least-squares parabola through the points y[lo_i:hi_i] (sorted y),
    evaluated at y_i: window sums of the moments by cumulative sums, centred on the mean y."""
    yc = y - y.mean()
    cols = [np.ones_like(yc), yc, yc ** 2, yc ** 3, yc ** 4, z, z * yc, z * yc ** 2]
    c = [np.concatenate([[0.0], np.cumsum(v)]) for v in cols]
    S = [ci[hi] - ci[lo] for ci in c]  # window sums
    out = np.empty_like(z)
    for i in range(len(z)):
        A = np.array([[S[0][i], S[1][i], S[2][i]], [S[1][i], S[2][i], S[3][i]], [S[2][i], S[3][i], S[4][i]]])
        b = np.array([S[5][i], S[6][i], S[7][i]])
        try:
            p0, p1, p2 = np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            out[i] = np.nan
            continue
        out[i] = p0 + p1 * yc[i] + p2 * yc[i] ** 2
    return out
