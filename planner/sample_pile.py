"""The bundled sample pile: a deterministic, synthetic LiDAR scan of a pile of loose material with
the look of the paper's Fig. 8, the embedded default every later stage (planner, FMU, HIL demo)
runs on.

Run ``python -m planner.sample_pile --out FILE`` to regenerate it (``planner/data/sample_pile.ply``
is what this script writes with the default parameters; the tests check that regenerating gives
the identical file). Nothing here is measured: the pile and the scanners are a model, chosen so
that the paper's dig (Table 3 bounds, V_n = 0.16 m^3, b = 0.66 m) is feasible on it.

The pile (frame of the rig: x lateral, y forward from the slew axis, z up, ground at z = 0). Along
a section x = const, with s = y - y_toe(x) the distance past the toe, the height is
``smax(smin(m(x) s, z_top(x, s), r_crest), 0, r_toe)`` (smooth hyperbolic min/max with rounding
widths r), plus a few low lumps of material on the face and top:

* the toe line ``y_toe(x) = toe_y_m + toe_curve_per_m (x - dig_x_m)^2``: the face is concave in
  plan, nearest to the machine at the dig plane, where the last cuts were taken;
* the face slope ``m(x)`` goes from ``face_deg`` at the dig plane (a face freshly cut by the
  dipper stands steeper than loose material at rest) to the angle of repose ``repose_deg``
  (37-40 degrees for loose blasted rock or gravel) on the flanks, |x - dig_x_m| > ~3 m, where
  the material has slumped;
* the top ``z_top = crest_m(x) + top_slope s``: the rounded crest where face and top meet, and a
  top rising gently towards the back of the pile.

The scanners model two 0.1 deg (vertical) x 0.2 deg (horizontal) LiDARs on the machine near the
slew axis, one tilted down for the lower part of the face and the ground before the toe, one for the
upper part and the top (the paper's Section 3.1). Each ray of the angular grid is cast onto the
height field (marched, then bisected to the first crossing), its range gets Gaussian noise whose
standard deviation grows with range, and returns are kept with a probability that falls with
range; a fixed random subset of the grid is kept so the file holds 50k-200k points. The density
of points thus falls with range like a real scan. Only +, -, *, / and sqrt act on the height
field (IEEE-exact everywhere) and the random numbers come from a seeded PCG64 generator, so the
output is the same bit for bit on every run.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PileParams:
    """Geometry of the synthetic pile (metres, degrees)."""

    dig_x_m: float = 1.0  # the dig plane (rig.dig.plane_x_m) where the face was last cut
    toe_y_m: float = 2.05  # toe at the dig plane, forward of the slew axis
    toe_curve_per_m: float = 0.03  # toe recedes by this times (x - dig_x)^2 on the flanks
    face_deg: float = 66.5  # face angle at the dig plane (freshly cut face)
    repose_deg: float = 38.0  # angle of repose of the loose material (flanks)
    face_width_m: float = 2.5  # half width over which the face relaxes to the repose angle
    crest_m: float = 1.40  # height of the crest (top line at the toe) at the dig plane
    crest_tilt_per_m: float = 0.02  # the crest rises by this per metre of x
    top_slope: float = 0.03  # rise of the top per metre towards the back (dz/dy)
    r_crest_m: float = 0.30  # rounding of the crest (width of the smooth min)
    r_toe_m: float = 0.15  # rounding of the toe (width of the smooth max)
    lumps: tuple[tuple[float, float, float, float], ...] = (
        # (x, y past the toe, height, radius) of lumps of material on the face and top
        (-1.2, 1.0, 0.06, 0.5),
        (2.8, 0.8, 0.05, 0.4),
        (0.2, 2.6, 0.07, 0.7),
        (3.3, 3.2, 0.06, 0.6),
        (-0.5, 4.2, 0.05, 0.8),
    )


@dataclass(frozen=True)
class Scanner:
    """One LiDAR: position (m), elevation window (deg, negative looking down), azimuth window
    (deg from +y towards +x), angular resolution (deg)."""

    x_m: float
    y_m: float
    z_m: float
    elevation_deg: tuple[float, float]
    azimuth_deg: tuple[float, float]
    vertical_res_deg: float = 0.1
    horizontal_res_deg: float = 0.2


@dataclass(frozen=True)
class ScanParams:
    """The two scanners, the noise and the subsampling."""

    scanners: tuple[Scanner, ...] = (
        Scanner(0.5, 0.3, 2.20, (-70.0, -14.0), (-65.0, 75.0)),  # lower part and ground
        Scanner(0.5, 0.3, 2.70, (-32.0, -12.0), (-65.0, 75.0)),  # upper part and top
    )
    keep_fraction: float = 0.36  # fraction of the angular grid kept (the file stays < 200k points)
    max_range_m: float = 6.0  # returns beyond this are dropped
    noise_m: float = 0.008  # range noise standard deviation at zero range
    noise_per_m: float = 0.0012  # ... growing by this per metre of range (1-2 cm over the scene)
    dropout_range_m: float = 14.0  # a return survives with probability 1 / (1 + (range / this)^2)
    march_steps: int = 64  # samples per ray between the top of the pile and the ground
    bisect_steps: int = 22  # bisection refinements of the first crossing (bracket / 4e6)
    seed: int = 20240607


# --- the height field --------------------------------------------------------------------------


def _smin(a, b, r):
    return 0.5 * (a + b - np.sqrt((a - b) * (a - b) + r * r))


def _smax(a, b, r):
    return 0.5 * (a + b + np.sqrt((a - b) * (a - b) + r * r))


def pile_height(x, y, p: PileParams = PileParams()):
    """Height z (m) of the synthetic pile at (x, y) in m (arrays broadcast)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    dx = x - p.dig_x_m
    s = y - (p.toe_y_m + p.toe_curve_per_m * dx * dx)
    m_face = math.tan(math.radians(p.face_deg))
    m_rep = math.tan(math.radians(p.repose_deg))
    q = dx / p.face_width_m
    near = 1.0 / (1.0 + q * q) ** 2  # 1 at the dig plane, 0.04 at 2.3 face widths
    m = m_rep + (m_face - m_rep) * near
    top = p.crest_m + p.crest_tilt_per_m * dx + p.top_slope * s
    z = _smax(_smin(m * s, top, p.r_crest_m), 0.0, p.r_toe_m)
    on_pile = np.clip(z / 0.3, 0.0, 1.0)  # lumps only where there is material
    for lx, ls, lh, lr in p.lumps:
        ex = (x - lx) / lr
        es = (s - ls) / lr
        z = z + on_pile * lh / (1.0 + ex * ex + es * es) ** 2
    return z


# --- the scan ----------------------------------------------------------------------------------


def _directions(sc: Scanner) -> np.ndarray:
    """Unit ray directions of the scanner's full angular grid, (n, 3)."""
    n_el = int(round((sc.elevation_deg[1] - sc.elevation_deg[0]) / sc.vertical_res_deg)) + 1
    n_az = int(round((sc.azimuth_deg[1] - sc.azimuth_deg[0]) / sc.horizontal_res_deg)) + 1
    # Python's math (the platform libm) on the few unique angles, so the grid does not depend on
    # numpy's vectorised trigonometry
    el = [math.radians(sc.elevation_deg[0] + i * sc.vertical_res_deg) for i in range(n_el)]
    az = [math.radians(sc.azimuth_deg[0] + j * sc.horizontal_res_deg) for j in range(n_az)]
    ce, se = np.array([math.cos(a) for a in el]), np.array([math.sin(a) for a in el])
    ca, sa = np.array([math.cos(a) for a in az]), np.array([math.sin(a) for a in az])
    d = np.empty((n_el, n_az, 3))
    d[:, :, 0] = ce[:, None] * sa[None, :]
    d[:, :, 1] = ce[:, None] * ca[None, :]
    d[:, :, 2] = se[:, None]
    return d.reshape(-1, 3)


def _cast(o: np.ndarray, d: np.ndarray, height, s: ScanParams, h_max: float,
          z_floor: float = 0.0) -> np.ndarray:
    """Range t (m) of the first crossing of each downward ray with the height field
    ``height(x, y)`` (m), nan if none. ``z_floor`` is the lowest the field goes (0 for a pile on
    level ground at z = 0; below 0 for tilted ground)."""
    t_top = np.maximum((o[2] - h_max) / -d[:, 2], 0.0)  # above h_max the ray cannot hit
    # the height field is >= z_floor, so the ray hits by that level at the latest; beyond the
    # range limit a hit is dropped anyway
    t_ground = np.minimum((o[2] - z_floor) / -d[:, 2], s.max_range_m + 0.5)
    t_top = np.minimum(t_top, t_ground)
    frac = np.linspace(0.0, 1.0, s.march_steps + 1)
    t = t_top[:, None] + (t_ground - t_top)[:, None] * frac[None, :]
    gap = o[2] + t * d[:, 2:3] - height(o[0] + t * d[:, 0:1], o[1] + t * d[:, 1:2])
    below = gap <= 0.0
    first = np.argmax(below, axis=1)  # first sample at or below the surface
    hit = below[np.arange(t.shape[0]), first] & (first > 0)
    rows = np.flatnonzero(hit)
    lo = t[rows, first[rows] - 1]
    hi = t[rows, first[rows]]
    dr = d[rows]
    for _ in range(s.bisect_steps):
        mid = 0.5 * (lo + hi)
        g = o[2] + mid * dr[:, 2] - height(o[0] + mid * dr[:, 0], o[1] + mid * dr[:, 1])
        above = g > 0.0
        lo = np.where(above, mid, lo)
        hi = np.where(above, hi, mid)
    out = np.full(t.shape[0], np.nan)
    out[rows] = 0.5 * (lo + hi)
    return out


def generate(pile: PileParams = PileParams(), scan: ScanParams = ScanParams()) -> np.ndarray:
    """The synthetic scan: an (N, 3) float32 array of x, y, z in m, in scanner order."""
    rng = np.random.default_rng(scan.seed)
    # the highest point of the pile bounds the march from above
    gx, gy = np.meshgrid(np.linspace(-8, 10, 181), np.linspace(0, 12, 241))
    h_max = float(pile_height(gx, gy, pile).max()) + 0.2
    out = []
    for sc in scan.scanners:
        d = _directions(sc)
        keep = rng.random(d.shape[0]) < scan.keep_fraction
        d = d[keep & (d[:, 2] < -1e-3)]
        o = np.array([sc.x_m, sc.y_m, sc.z_m])
        t = _cast(o, d, lambda x, y: pile_height(x, y, pile), scan, h_max)
        t = t + (scan.noise_m + scan.noise_per_m * np.nan_to_num(t)) * rng.standard_normal(t.size)
        survive = rng.random(t.size) < 1.0 / (1.0 + (np.nan_to_num(t) / scan.dropout_range_m) ** 2)
        ok = np.isfinite(t) & (t > 0.0) & (t < scan.max_range_m) & survive
        out.append(o[None, :] + t[ok, None] * d[ok])
    return np.concatenate(out).astype(np.float32)


def write_ply(points: np.ndarray, path: Path) -> None:
    """Binary little-endian PLY with float32 x, y, z (readable by plyfile, CloudCompare, PCL)."""
    from plyfile import PlyData, PlyElement

    v = np.empty(points.shape[0], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = points[:, 0], points[:, 1], points[:, 2]
    el = PlyElement.describe(v, "vertex")
    PlyData([el], text=False, byte_order="<",
            comments=["synthetic pile scan written by python -m planner.sample_pile",
                      "frame: x lateral, y forward from the slew axis, z up, metres"]).write(str(path))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m planner.sample_pile", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, metavar="FILE", help="output .ply file")
    args = ap.parse_args(argv)
    pts = generate()
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_ply(pts, path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    print(f"wrote {path}: {pts.shape[0]} points, sha256 {digest[:16]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
