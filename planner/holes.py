"""Occlusion holes: the parts of the dig area a scan has no points in.

The PRS surface is defined everywhere, but it is only a measurement where there are points; in a
region the LiDAR could not see (behind a boulder, in the shadow of the crest, beyond the scan's
fan) the polynomial is extrapolated. An occupancy grid of `hole_cell_m` square cells over the
cropped cloud's support (the bounding box of its x, y, widened to the dig strip when that reaches
further, inside the crop box) marks the cells without a point; 4-connected empty cells form a
region (scipy.ndimage.label), and a region of at least `hole_min_area_m2` is a hole. A hole is
reported with its extent (the bounding box of its cells), its area, and whether it touches the
edge of the grid (the scan's coverage ends there) or lies inside (an occlusion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class Hole:
    x_m: tuple[float, float]
    y_m: tuple[float, float]
    area_m2: float
    cells: int
    at_edge: bool  # touches the edge of the grid: the scan's coverage ends there
    label: int = 0

    def describe(self) -> str:
        where = "at the edge of the scan" if self.at_edge else "inside the scan"
        return (f"x [{self.x_m[0]:.2f}, {self.x_m[1]:.2f}] m, y [{self.y_m[0]:.2f}, "
                f"{self.y_m[1]:.2f}] m ({self.area_m2:.2f} m², {where})")

    def to_dict(self) -> dict:
        return {"x_m": list(self.x_m), "y_m": list(self.y_m), "area_m2": self.area_m2,
                "cells": self.cells, "at_edge": self.at_edge}


@dataclass(frozen=True)
class Coverage:
    """The occupancy grid and its holes. Cell (i, j) spans x0 + i c .. x0 + (i + 1) c and
    y0 + j c .. y0 + (j + 1) c."""

    x0_m: float
    y0_m: float
    cell_m: float
    occupied: np.ndarray  # (nx, ny) bool
    labels: np.ndarray  # (nx, ny) int: the hole's label, 0 for occupied cells and small gaps
    holes: tuple[Hole, ...]

    @property
    def x_m(self) -> tuple[float, float]:
        return (self.x0_m, self.x0_m + self.occupied.shape[0] * self.cell_m)

    @property
    def y_m(self) -> tuple[float, float]:
        return (self.y0_m, self.y0_m + self.occupied.shape[1] * self.cell_m)

    @property
    def occupied_fraction(self) -> float:
        return float(self.occupied.mean()) if self.occupied.size else 0.0

    def _cells(self, x_box, y_box) -> tuple[slice, slice]:
        c = self.cell_m
        nx, ny = self.occupied.shape
        i0 = int(np.clip(np.floor((x_box[0] - self.x0_m) / c), 0, nx))
        i1 = int(np.clip(np.ceil((x_box[1] - self.x0_m) / c), 0, nx))
        j0 = int(np.clip(np.floor((y_box[0] - self.y0_m) / c), 0, ny))
        j1 = int(np.clip(np.ceil((y_box[1] - self.y0_m) / c), 0, ny))
        return slice(i0, max(i1, i0 + 1) if i0 < nx else i0), slice(j0, max(j1, j0 + 1) if j0 < ny else j0)

    def holes_in(self, x_box, y_box) -> tuple[Hole, ...]:
        """The holes with at least one cell in the box x_box x y_box (m)."""
        si, sj = self._cells(x_box, y_box)
        found = set(np.unique(self.labels[si, sj]).tolist()) - {0}
        return tuple(h for h in self.holes if h.label in found)

    def to_dict(self) -> dict:
        return {"cell_m": self.cell_m, "x_m": list(self.x_m), "y_m": list(self.y_m),
                "occupied_fraction": self.occupied_fraction,
                "holes": [h.to_dict() for h in self.holes]}


def find_holes(points: np.ndarray, x_box, y_box, cell_m: float, min_area_m2: float) -> Coverage:
    """The occupancy grid of `points` (N, >= 2; x, y used) over x_box x y_box (m) and its holes,
    largest first."""
    c = float(cell_m)
    nx = max(1, int(np.ceil((x_box[1] - x_box[0]) / c - 1e-9)))
    ny = max(1, int(np.ceil((y_box[1] - y_box[0]) / c - 1e-9)))
    P = np.asarray(points)
    i = np.floor((P[:, 0] - x_box[0]) / c).astype(np.int64)
    j = np.floor((P[:, 1] - y_box[0]) / c).astype(np.int64)
    inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    occupied = np.zeros((nx, ny), dtype=bool)
    occupied[i[inside], j[inside]] = True
    lab, n = ndimage.label(~occupied)  # 4-connected: a diagonal chain of cells is not one hole
    holes = []
    labels = np.zeros_like(lab)
    if n:
        sizes = np.bincount(lab.ravel(), minlength=n + 1)
        big = sizes * c * c >= min_area_m2 - 1e-12
        big[0] = False
        labels = np.where(big[lab], lab, 0)
        edge = set(np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])).tolist())
        for k, (si, sj) in enumerate(ndimage.find_objects(lab), start=1):
            if big[k]:
                holes.append(Hole((x_box[0] + si.start * c, min(x_box[0] + si.stop * c, x_box[1])),
                                  (y_box[0] + sj.start * c, min(y_box[0] + sj.stop * c, y_box[1])),
                                  float(sizes[k]) * c * c, int(sizes[k]), k in edge, k))
    holes.sort(key=lambda h: -h.area_m2)
    return Coverage(float(x_box[0]), float(y_box[0]), c, occupied, labels, tuple(holes))
