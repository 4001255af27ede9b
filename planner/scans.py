"""Real scans to the one machine-frame cloud the fit sees: read, place, merge, crop, clean, check.

`prepare_files(paths, rig)` is what `hil surface`, `hil plan` and a scenario's `cloud` list call:

1. each scan is read (`planner.cloud.read_cloud`) and placed in the machine frame by its pose:
   its sidecar `<file>.pose.toml` if there is one, else the rig's `[lidar]` (`planner.pose`);
2. each placed scan is cropped by the rig's `[surface]` box (a scan with no point in the box is
   an error naming it: most often a wrong pose);
3. the scans are merged: their points are concatenated, each remembering its sensor's origin;
4. dust and rain returns are removed (`planner.outliers`, rig `[scan]`), ranges measured from
   each point's own sensor;
5. the occupancy grid finds occlusion holes (`planner.holes`); those inside the scan and in the
   dig strip (the dig plane x = dig.plane_x_m widened by the dipper width, from the crowd shaft
   to the reach) become warnings naming their extent; once the dig is planned, `check_dig`
   refuses a start in a hole and warns of any hole the dig crosses, inside or at the edge.

Merging does no density equalisation: measured on the sample pile's two scanners, doubling the
density of the overlap band moved the fit's RMSE against the true surface by 3 mm (docs/scans.md),
less than the range fall-off of a single scan's density does.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.cloud import CloudError, crop_to_rig, read_cloud, sample_pile_path
from planner.errors import shown
from planner.holes import Coverage, Hole, find_holes
from planner.outliers import remove_outliers
from planner.pose import Pose, pose_for

log = logging.getLogger(__name__)

GROUND_TOLERANCE_M = 0.15  # [X] the ground of a placed cloud should sit at z = 0 within this ...
GROUND_TILT_MAX_DEG = 5.0  # [X] ... and be level within this (a wrong pitch or roll tilts it; the fit reads 1.9° on the level sample pile, whose ground is a narrow strip before a rounded toe)
GROUND_CELLS_FRACTION = 0.25  # the lowest quarter of the cells' lowest points start the ground fit
GROUND_BAND_M = 0.02  # then the cells within this of the plane are the ground (a few rounds)
MIN_POINTS = 10  # fewer points left after cleaning cannot carry a surface


class ScanError(CloudError):
    """Scans that cannot be planned on (nothing left after cleaning, a hole where the dig
    starts); the message names the files and the rig key to change."""


@dataclass(frozen=True)
class Scan:
    """One scan as read: points in its sensor frame and the pose that places it."""

    source: str
    points: np.ndarray  # (N, 3) sensor frame
    pose: Pose
    name: str = ""


@dataclass(frozen=True)
class ScanReport:
    source: str
    name: str  # the file name, for figure titles
    pose: Pose
    n_raw: int
    n_crop: int
    n_outliers: int

    def to_dict(self) -> dict:
        return {"source": self.source, "pose": self.pose.to_dict(), "n_points_raw": self.n_raw,
                "n_points_crop": self.n_crop, "n_outliers": self.n_outliers}


@dataclass(frozen=True)
class PreparedCloud:
    """The merged, cropped, cleaned cloud in the machine frame and what was done to get it."""

    points: np.ndarray  # (M, 3) machine frame
    source: str  # the scans' names, for messages
    scans: tuple[ScanReport, ...]
    outliers: dict  # rule, k, spacing factor, threshold, removed
    coverage: Coverage
    dig_x_m: tuple[float, float]
    dig_y_m: tuple[float, float]
    ground: dict  # z_m at the dig plane, tilt_deg, slopes, cells: the plane under the pile
    warnings: tuple[str, ...] = field(default=())

    @property
    def n_raw(self) -> int:
        return sum(s.n_raw for s in self.scans)

    @property
    def n_crop(self) -> int:
        return sum(s.n_crop for s in self.scans)

    @property
    def n_outliers(self) -> int:
        return sum(s.n_outliers for s in self.scans)

    @property
    def dig_holes(self) -> tuple[Hole, ...]:
        return self.coverage.holes_in(self.dig_x_m, self.dig_y_m)

    def summary(self) -> str:
        """The lines `hil surface` and `hil plan` print about the scans."""
        lines = []
        for s in self.scans:
            pose = "machine frame" if s.pose.is_identity else _pose_text(s.pose)
            lines.append(f"{s.source}: {s.n_raw} points ({pose}), {s.n_crop} in the crop box, "
                         f"{s.n_outliers} outliers removed")
        if len(self.scans) > 1:
            lines.append(f"merged: {self.n_raw} points, {self.n_crop} in the crop box, "
                         f"{self.n_outliers} outliers removed, {len(self.points)} fitted")
        holes = self.coverage.holes
        dig = self.dig_holes
        lines.append(f"coverage: {self.coverage.occupied_fraction:.1%} of {self.coverage.cell_m:g} m cells "
                     f"occupied; {len(holes)} hole(s), {len(dig)} in the dig strip x "
                     f"[{self.dig_x_m[0]:.2f}, {self.dig_x_m[1]:.2f}], y [{self.dig_y_m[0]:.2f}, "
                     f"{self.dig_y_m[1]:.2f}] m")
        for h in holes[:8]:
            lines.append(f"  hole {h.describe()}{'  <- dig strip' if h in dig else ''}")
        if len(holes) > 8:
            lines.append(f"  ... {len(holes) - 8} more in the json")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "scans": [s.to_dict() for s in self.scans], "n_points_raw": self.n_raw,
            "n_points_crop": self.n_crop, "n_outliers": self.n_outliers,
            "n_points": int(len(self.points)), "outliers": self.outliers,
            "coverage": self.coverage.to_dict(),
            "dig_strip": {"x_m": list(self.dig_x_m), "y_m": list(self.dig_y_m),
                          "holes": [h.to_dict() for h in self.dig_holes]},
            "ground": self.ground, "warnings": list(self.warnings),
        }


def _pose_text(p: Pose) -> str:
    x, y, z = p.translation_m
    r, q, w = p.rpy_deg
    return (f"pose from {p.source}: at ({x:.3f}, {y:.3f}, {z:.3f}) m, axes {p.axes}, roll {r:g}°, "
            f"pitch {q:g}°, yaw {w:g}°")


def read_scans(paths: Sequence[str | Path], rig) -> list[Scan]:
    """Read each file with its pose (sidecar or rig); no paths: the bundled sample pile."""
    if not paths:
        p = sample_pile_path()
        return [Scan(f"{p.name} (bundled sample pile)", read_cloud(p), pose_for(None, rig), p.name)]
    return [Scan(shown(p), read_cloud(p), pose_for(p, rig), shown(Path(p).name)) for p in paths]


def dig_strip(rig) -> tuple[tuple[float, float], tuple[float, float]]:
    """Where a dig can touch the pile: the dig plane widened by the dipper width, from the crowd
    shaft (or the crop box's near edge) to the reach at the shaft's height (or its far edge)."""
    from planner.geometry import Geometry
    from planner.plan import reach_m

    geo = Geometry.from_structure(rig.structure)
    half = 0.5 * rig.material.dipper_width_m
    x0 = rig.dig.plane_x_m
    cy = rig.surface.crop_y_m
    y_lo = max(cy[0], geo.O_y_m)
    y_hi = min(cy[1], geo.O_y_m + reach_m(rig))
    return (x0 - half, x0 + half), (y_lo, max(y_hi, y_lo))


def prepare(scans: Sequence[Scan], rig) -> PreparedCloud:
    """Place, crop, merge, clean and check scans (module docstring); errors name the scan."""
    if not scans:
        raise ScanError("no scan to prepare (give at least one point-cloud file)")
    sp, st = rig.surface, rig.scan
    placed, origins, crops = [], [], []
    for i, s in enumerate(scans):
        where = s.source if s.pose.is_identity else f"{s.source} placed by the pose from {s.pose.source}"
        P = crop_to_rig(s.pose.apply(s.points), sp, where)
        placed.append(P)
        origins.append(np.full(len(P), i, dtype=np.int32))
        crops.append(len(P))
    P = np.concatenate(placed) if len(placed) > 1 else placed[0]
    scan_of = np.concatenate(origins)
    origin_m = np.stack([s.pose.origin_m for s in scans])[scan_of]
    label = " + ".join(s.source for s in scans)
    if st.outlier_removal:
        res = remove_outliers(P, origin_m, st.outlier_k, st.outlier_spacing_factor)
        keep = res.keep
        removed = np.bincount(scan_of[~keep], minlength=len(scans))
        outliers = {"rule": "log(mean k-NN distance / range) > median + log(spacing_factor)",
                    "k": st.outlier_k, "spacing_factor": st.outlier_spacing_factor, "threshold": _finite(res.threshold),
                    "removed": res.removed}
        P = P[keep]
    else:
        removed = np.zeros(len(scans), dtype=np.int64)
        outliers = {"rule": "off (scan.outlier_removal = false)", "removed": 0}
    if len(P) < MIN_POINTS:
        raise ScanError(f"{label}: {len(P)} point(s) left after outlier removal of "
                        f"{sum(crops)} in the crop box; need at least {MIN_POINTS} (rig "
                        f"scan.outlier_spacing_factor = {st.outlier_spacing_factor:g}, or "
                        f"scan.outlier_removal = false)")
    reports = tuple(ScanReport(s.source, s.name or s.source, s.pose, len(s.points), n, int(r))
                    for s, n, r in zip(scans, crops, removed))
    dig_x, dig_y = dig_strip(rig)
    cov = find_holes(P, *_grid_box(P, dig_x, dig_y, sp), st.hole_cell_m, st.hole_min_area_m2)
    ground = ground_plane(P, st.hole_cell_m, rig.dig.plane_x_m, float(np.mean(dig_y)))
    warnings = []
    if abs(ground["z_m"]) > GROUND_TOLERANCE_M or ground["tilt_deg"] > GROUND_TILT_MAX_DEG:
        warnings.append(f"{label}: the ground under the pile is at z = {ground['z_m']:.2f} m at the "
                        f"dig plane and tilted by {ground['tilt_deg']:.1f}° (the machine frame puts it "
                        f"at 0, level): check the LiDAR pose (rig [lidar] or the scan's .pose.toml "
                        f"sidecar), unless the ground really is so")
    for h in cov.holes_in(dig_x, dig_y):
        # an occlusion inside the scan is news; where the scan's coverage ends (the near-field
        # blind zone, beyond the fan) the dig is checked once planned (check_dig)
        if not h.at_edge:
            warnings.append(f"{label}: no points in {h.describe()}, in the dig strip: the surface "
                            f"is extrapolated there")
    for w in warnings:  # the callers print or log them (hil surface, hil plan, the session)
        log.debug("%s", w)
    return PreparedCloud(P, label, reports, outliers, cov, dig_x, dig_y, ground, tuple(warnings))


def ground_plane(P: np.ndarray, cell_m: float, x0_m: float, y0_m: float) -> dict:
    """The plane z = a + b (x - x0) + c (y - y0) under the pile, fitted to the lowest point of
    each cell: first to the lowest quarter of them, then twice to the cells within GROUND_BAND_M
    of the plane. A wrong pose shows as a ground away from z = 0 or tilted."""
    cell = np.floor(P[:, :2] / cell_m).astype(np.int64)
    key = cell[:, 0] * 1_000_003 + cell[:, 1]
    order = np.lexsort((P[:, 2], key))
    ks = key[order]
    first = order[np.r_[True, ks[1:] != ks[:-1]]]  # the lowest point of each cell
    low = P[first]
    use = low[:, 2] <= np.quantile(low[:, 2], GROUND_CELLS_FRACTION)
    A = np.column_stack([np.ones(len(low)), low[:, 0] - x0_m, low[:, 1] - y0_m])
    coef = np.zeros(3)
    for _ in range(5):
        if np.count_nonzero(use) < 3:
            break
        coef = np.linalg.lstsq(A[use], low[use, 2], rcond=None)[0]
        use = np.abs(A @ coef - low[:, 2]) <= GROUND_BAND_M
    tilt = math.degrees(math.atan(math.hypot(coef[1], coef[2])))
    return {"z_m": float(coef[0]), "slope_x": float(coef[1]), "slope_y": float(coef[2]),
            "tilt_deg": tilt, "at_m": [x0_m, y0_m], "cells": int(np.count_nonzero(use))}


def _grid_box(P, dig_x, dig_y, sp):
    """The occupancy grid's box: the cloud's extent widened to the dig strip, inside the crop box."""
    x = (max(sp.crop_x_m[0], min(float(P[:, 0].min()), dig_x[0])),
         min(sp.crop_x_m[1], max(float(P[:, 0].max()), dig_x[1])))
    y = (max(sp.crop_y_m[0], min(float(P[:, 1].min()), dig_y[0])),
         min(sp.crop_y_m[1], max(float(P[:, 1].max()), dig_y[1])))
    return x, y


def prepare_files(paths: Sequence[str | Path], rig) -> PreparedCloud:
    """`prepare(read_scans(paths, rig), rig)`."""
    return prepare(read_scans(paths, rig), rig)


def check_dig(prepared: PreparedCloud, start_y_m: float, path_y_m: tuple[float, float], rig) -> list[str]:
    """Holes along a planned dig: a hole over the dig plane within dig.toe_tolerance_m of the start
    raises ScanError (rig scan.hole_at_start = "error") or is a warning ("warn"); holes in the
    strip over the teeth's y range `path_y_m` are warnings. Returns the warnings."""
    x0 = rig.dig.plane_x_m
    tol = rig.dig.toe_tolerance_m
    cov = prepared.coverage
    at_start = cov.holes_in((x0, x0), (start_y_m - tol, start_y_m + tol))
    out = []
    for h in at_start:
        msg = (f"{prepared.source}: the dig starts at y = {start_y_m:.2f} m in the plane x = {x0:g} m, "
               f"inside a hole of the scan, {h.describe()}: the toe is not observed")
        if rig.scan.hole_at_start == "error":
            raise ScanError(msg + "; scan the toe (or merge a scan that sees it), or set rig "
                                  "scan.hole_at_start = \"warn\"")
        out.append(msg)
    lo, hi = float(min(path_y_m)), float(max(path_y_m))
    for h in cov.holes_in(prepared.dig_x_m, (lo, hi)):
        if h not in at_start:
            out.append(f"{prepared.source}: the dig from y = {lo:.2f} to {hi:.2f} m crosses a hole of "
                       f"the scan, {h.describe()}: the surface there is extrapolated")
    for w in out:
        log.debug("%s", w)
    return out


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None
