"""Dust and rain returns out of a scan: range-normalised statistical outlier removal.

A return from a dust particle or a rain drop hangs in the air, away from the surface the other
returns sample, so its neighbours are far. Classic statistical outlier removal (PCL's
StatisticalOutlierRemoval) takes each point's mean distance d to its k nearest neighbours and
drops points with d > mean(d) + n std(d). On a LiDAR scan that rule is poorly founded twice over:
with a fixed angular resolution the spacing of surface returns grows in proportion to the range
r, so d is a wide, skewed mixture (near returns 1 cm apart, far ones 5 cm) and one threshold on
it keeps dust near the sensor and drops real far returns; and mean + n std is a quantile, not a
test: on a clean scan it still drops the tail beyond n sigma (2.3 % at n = 2), while on a dusty
one the dust inflates std and hides itself. This module uses instead

    s = log(d / r),   outlier if s > median(s) + log(spacing_factor)

d / r is the angular spacing of the returns, the same for surface returns at any range (up to the
incidence angle); the median is the typical surface return's (dust stays far below half of the
returns); and spacing_factor says what an outlier is in the scan's own terms: a return whose
neighbours are more than spacing_factor times farther apart than a surface return at its range.
r is measured from each point's own sensor (the scan's pose origin). Measured on the cropped
sample pile with 3 % dust returns along the rays of its two scanners (benchmarks/bench_scans.py,
docs/scans.md): k = 8, factor 3 removes 100 % of them and 0.01 % of the real returns, with or
without the dust; the classic rule at n = 2 removes the dust too, but 4.6 % of the real returns
of the same pile scanned clean.

Neighbours come from scipy.spatial.cKDTree (one query for all points, one worker thread so a
busy rig computer is not fought over); the rest is numpy over arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

MIN_RANGE_M = 1e-3  # a return at the sensor itself has no meaningful range: clamp, it drops out
MIN_SPACING_M = 1e-6  # duplicated points (d = 0) must not make log(d) -inf


@dataclass(frozen=True)
class OutlierResult:
    keep: np.ndarray  # (N,) bool, True for the points kept
    threshold: float  # on s = log(d / r)
    k: int
    spacing_factor: float

    @property
    def removed(self) -> int:
        return int(self.keep.size - np.count_nonzero(self.keep))


def spacing_statistic(points: np.ndarray, origins: np.ndarray, k: int, workers: int = 1) -> np.ndarray:
    """s = log(mean distance to the k nearest neighbours / range from the sensor), (N,).

    origins: (3,) one sensor, or (N, 3) each point's sensor."""
    tree = cKDTree(points)
    # queried in the tree's leaf order, neighbouring queries walk the same nodes (cache): a few
    # per cent faster than the scan's own order, for free
    order = tree.indices
    d, _ = tree.query(points[order], k=k + 1, workers=workers)  # the first neighbour: the point itself
    mean_d = np.empty(len(points))
    mean_d[order] = np.maximum(d[:, 1:].mean(axis=1), MIN_SPACING_M)
    r = np.maximum(np.linalg.norm(points - origins, axis=1), MIN_RANGE_M)
    return np.log(mean_d / r)


def remove_outliers(points: np.ndarray, origins: np.ndarray, k: int = 8, spacing_factor: float = 3.0,
                    workers: int = 1) -> OutlierResult:
    """Which points to keep (see the module docstring for the rule). A cloud of k points or
    fewer is kept whole: there are no k neighbours to judge by."""
    P = np.asarray(points, dtype=float)
    if P.shape[0] <= k:
        return OutlierResult(np.ones(P.shape[0], dtype=bool), float("inf"), k, spacing_factor)
    s = spacing_statistic(P, origins, k, workers)
    threshold = float(np.median(s) + np.log(spacing_factor))
    return OutlierResult(s <= threshold, threshold, k, spacing_factor)
