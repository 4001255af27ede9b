"""A corpus of pile scans the rig has never seen: seeded, deterministic, with the truth beside them.

`pile_spec(seed)` draws one pile and one scan set-up from a seeded generator; `generate_scan(spec)`
casts the LiDAR rays onto it and returns the points (machine frame, as the bundled sample pile:
x lateral, y forward from the slew axis, z up, metres) with the truth (toe, crest, face angle) the
planner's estimates are checked against; `write_scan(scan, path)` writes every format
`planner.cloud.read_cloud` reads, chosen by suffix. The tests and `benchmarks/bench_corpus.py`
plan on these piles; ``hil pile generate --seed N --out FILE`` writes one for a user.

The pile along a section x = const, with s = y - y_toe(x) the distance past the toe and g(x, y)
the ground, is ``g + smax(smin(m(x) s, top(x, s), r_crest), 0, r_toe) + boulders``:

* the ground g = tan(pitch) y + tan(roll) x + ripple: the machine stands on it at the slew axis
  (g = 0 there) and it tilts away; a small undulation (1-3 cm) stands for tracks and spill;
* the toe line ``y_toe(x) = toe_y_m + toe_curve_per_m (x - dig_x)^2`` (curvature in plan: concave
  where the last cuts were taken, convex for a fresh dump);
* the face slope m(x) eases from ``face_deg`` at the dig plane to the angle of repose on the
  flanks, over ``face_width_m``; the top rises from the crest height by ``top_slope`` per metre;
* boulders: smooth bumps 0.1-0.3 m high on the face and the top, one of them often on the face in
  the dig plane;
* dust: a fraction of the rays return from the air in front of the surface (dust or rain).

The truth is taken where the planner looks, in the dig plane x = dig_x_m: the toe (y, z) is where
the tangent at the steepest point of the face meets the ground plane (boulders and the ground's
ripple left out; `planner.start` estimates it from the points), ``crest_z_m`` the
height of the crest line (face meets top) above z = 0, ``face_deg`` the face angle above the
ground. The scanners are `planner.sample_pile`'s model (angular grid cast onto the height field,
range noise growing with range, dropout with range), with the mounting pose, resolution and kept
fraction drawn too. Same seed, same points, bit for bit.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.cloud import CloudError
from planner.sample_pile import Scanner, ScanParams, _cast, _directions, _smax, _smin

# Ranges the parameters are drawn from (uniform unless said). The toe range is the reach of the
# default rig's dipper at ground level: the crowd shaft O is at y = 1.135 m, 1.45 m high, and the
# teeth reach r_a + L_d = 2.59 m from it, so y <= 3.28 m on the ground; a toe beyond ~2.8 m leaves
# no reach for the cut.
RANGES = {
    "face_deg": (35.0, 75.0),
    "toe_y_m": (1.8, 2.8),
    "crest_h_m": (1.2, 2.2),
    "toe_curve_per_m": (-0.05, 0.12),
    "face_width_m": (1.5, 4.0),
    "repose_deg": (35.0, 40.0),
    "crest_tilt_per_m": (-0.04, 0.04),
    "top_slope": (-0.02, 0.08),
    "r_crest_m": (0.15, 0.40),
    "r_toe_m": (0.05, 0.20),
    "pitch_deg": (-2.0, 2.0),
    "roll_deg": (-2.0, 2.0),
    "ripple_m": (0.0, 0.03),
    "dust_fraction": (0.0, 0.02),
    "keep_fraction": (0.06, 0.25),
    "scanner_z_m": (2.0, 2.8),
    "scanner_y_m": (0.0, 0.6),
    "noise_m": (0.004, 0.015),
}
DIG_X_M = 1.0  # the default rig's dig plane (rig dig.plane_x_m)
MAX_BOULDERS = 3


class PileGenError(CloudError):
    """A pile parameter that cannot give a pile (unknown name, a value out of its sense)."""


@dataclass(frozen=True)
class PileSpec:
    """Everything drawn for one pile and its scan (metres, degrees)."""

    seed: int
    dig_x_m: float
    toe_y_m: float
    face_deg: float
    crest_h_m: float  # crest above the ground at the toe
    toe_curve_per_m: float
    face_width_m: float
    repose_deg: float
    crest_tilt_per_m: float
    top_slope: float
    r_crest_m: float
    r_toe_m: float
    pitch_deg: float  # ground rising towards +y
    roll_deg: float  # ground rising towards +x
    ripple_m: float
    boulders: tuple[tuple[float, float, float, float], ...]  # (x, s past the toe, height, radius)
    dust_fraction: float
    keep_fraction: float
    scanner_z_m: float
    scanner_y_m: float
    noise_m: float


@dataclass(frozen=True)
class PileTruth:
    """What the generator knows about the pile in the dig plane x = dig_x_m."""

    toe_y_m: float
    toe_z_m: float
    crest_y_m: float
    crest_z_m: float
    face_deg: float
    dig_x_m: float


@dataclass(frozen=True)
class PileScan:
    spec: PileSpec
    points: np.ndarray  # (N, 3) float64 x, y, z in m, machine frame
    truth: PileTruth
    dust_points: int = 0  # how many of the points are dust returns (in the air)
    meta: dict = field(default_factory=dict, compare=False)

    def height_m(self, x, y):
        """The true surface z (m) at (x, y) (without dust)."""
        return pile_height(x, y, self.spec)


def pile_spec(seed: int, **overrides) -> PileSpec:
    """Draw pile `seed`; keyword overrides (any PileSpec field) replace the drawn values.

    The draws do not depend on the overrides: pile 7 with face_deg=40 is pile 7 with only the
    face changed."""
    seed = int(seed)
    rng = np.random.default_rng([0x5_11E, seed])
    v = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in RANGES.items()}
    n_b = int(rng.integers(0, MAX_BOULDERS + 1))
    boulders = []
    for i in range(MAX_BOULDERS):
        on_dig_plane = rng.random() < 0.5
        bx = DIG_X_M + rng.uniform(-0.4, 0.4) if on_dig_plane else rng.uniform(-1.8, 3.8)
        frac = rng.uniform(0.2, 0.9)  # where on the face: fraction of the face's run
        h, r = rng.uniform(0.10, 0.30), rng.uniform(0.12, 0.30)
        if i < n_b:
            boulders.append((float(bx), float(frac), float(h), float(r)))
    names = {f.name for f in dataclasses.fields(PileSpec)}
    unknown = set(overrides) - names
    if unknown:
        raise PileGenError(f"pile_spec: unknown parameter(s) {', '.join(sorted(unknown))}; "
                           f"known: {', '.join(sorted(names - {'seed'}))}")
    v["dig_x_m"] = DIG_X_M
    v.update({k: val for k, val in overrides.items() if k != "boulders"})
    if "repose_deg" not in overrides:  # the flanks are never steeper than the face
        v["repose_deg"] = min(v["repose_deg"], v["face_deg"])
    # boulders sit at a fraction of the face's run, so they stay on a face whose angle or height
    # was overridden
    run_m = v["crest_h_m"] / math.tan(math.radians(min(max(v["face_deg"], 1.0), 89.0)))
    v["boulders"] = overrides.get("boulders", tuple((bx, f * run_m, h, r) for bx, f, h, r in boulders))
    v["seed"] = seed
    spec = PileSpec(**{n: (tuple(tuple(float(c) for c in b) for b in v[n]) if n == "boulders"
                           else v[n]) for n in names})
    if not 0.0 < spec.face_deg < 90.0 or spec.crest_h_m <= 0 or spec.keep_fraction <= 0:
        raise PileGenError(f"pile_spec({seed}): face_deg {spec.face_deg} must be in (0, 90), "
                           f"crest_h_m {spec.crest_h_m} and keep_fraction {spec.keep_fraction} > 0")
    return spec


def ground_m(x, y, spec: PileSpec):
    """Ground height (m): a plane through the slew axis tilted by pitch and roll, plus a ripple."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    g = math.tan(math.radians(spec.pitch_deg)) * y + math.tan(math.radians(spec.roll_deg)) * x
    if spec.ripple_m > 0:
        g = g + spec.ripple_m * np.sin(2.1 * y + 0.7 * x + spec.seed) * np.cos(1.3 * x - 0.4 * y)
    return g


def pile_height(x, y, spec: PileSpec):
    """Height z (m) of the pile (ground included) at (x, y) in m (arrays broadcast)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    dx = x - spec.dig_x_m
    s = y - (spec.toe_y_m + spec.toe_curve_per_m * dx * dx)
    m_face = math.tan(math.radians(spec.face_deg))
    m_rep = math.tan(math.radians(spec.repose_deg))
    q = dx / spec.face_width_m
    m = m_rep + (m_face - m_rep) / (1.0 + q * q) ** 2
    top = spec.crest_h_m + spec.crest_tilt_per_m * dx + spec.top_slope * s
    z = _smax(_smin(m * s, top, spec.r_crest_m), 0.0, spec.r_toe_m)
    on_pile = np.clip(z / 0.1, 0.0, 1.0)  # boulders rest on material, not in front of the toe
    for bx, bs, bh, br in spec.boulders:
        ex = (x - bx) / br
        es = (s - bs) / br
        z = z + on_pile * bh / (1.0 + ex * ex + es * es) ** 2
    return z + ground_m(x, y, spec)


def truth_of(spec: PileSpec) -> PileTruth:
    """The toe and crest in the dig plane (see the module docstring).

    The rounding of the crest and the toe moves the face off the line m s by a centimetre or two,
    so the toe is taken on the surface itself, as a surveyor would: the tangent at the steepest
    point of the face meets the ground plane. Boulders and the ground's ripple are left out: they
    are what an estimate has to be robust to, not part of the toe."""
    plain = dataclasses.replace(spec, boulders=(), ripple_m=0.0)
    m = math.tan(math.radians(spec.face_deg))
    y = np.linspace(spec.toe_y_m - 0.5, spec.toe_y_m + spec.crest_h_m / m + 0.5, 4001)
    h = pile_height(spec.dig_x_m, y, plain) - ground_m(spec.dig_x_m, y, plain)  # above the ground
    i = int(np.argmax(np.gradient(h, y)))
    m_s = float(np.gradient(h, y)[i])
    y_toe = float(y[i] - h[i] / m_s)
    y_crest = y_toe + spec.crest_h_m / m
    g_toe = float(ground_m(spec.dig_x_m, y_toe, plain))
    g_crest = float(ground_m(spec.dig_x_m, y_crest, spec))
    return PileTruth(y_toe, g_toe, y_crest, spec.crest_h_m + g_crest, spec.face_deg, spec.dig_x_m)


def scan_params(spec: PileSpec) -> ScanParams:
    """The two scanners of the sample pile's model at the drawn mounting height and position."""
    lo = Scanner(0.5, spec.scanner_y_m, spec.scanner_z_m, (-70.0, -12.0), (-65.0, 75.0))
    hi = Scanner(0.5, spec.scanner_y_m, spec.scanner_z_m + 0.5, (-32.0, -6.0), (-65.0, 75.0))
    return ScanParams(scanners=(lo, hi), keep_fraction=spec.keep_fraction, noise_m=spec.noise_m,
                      seed=spec.seed)


RAY_CHUNK = 16384  # rays cast at once (keeps the march's arrays in a few MB)


def generate_scan(spec: PileSpec) -> PileScan:
    """Cast the scanners' rays onto pile `spec`: points (float64, machine frame) and the truth."""
    scan = scan_params(spec)
    rng = np.random.default_rng([0x5CA7, spec.seed])

    def height(x, y):
        return pile_height(x, y, spec)

    gx, gy = np.meshgrid(np.linspace(-8, 10, 181), np.linspace(0, 12, 241))
    field_z = height(gx, gy)
    h_max = float(field_z.max()) + 0.4
    z_floor = float(field_z.min()) - 0.1
    out, dust = [], 0
    for sc in scan.scanners:
        d = _directions(sc)
        keep = rng.random(d.shape[0]) < scan.keep_fraction
        d = d[keep & (d[:, 2] < -1e-3)]
        o = np.array([sc.x_m, sc.y_m, sc.z_m])
        t = np.concatenate([_cast(o, d[i:i + RAY_CHUNK], height, scan, h_max, z_floor)
                            for i in range(0, d.shape[0], RAY_CHUNK)])
        t = t + (scan.noise_m + scan.noise_per_m * np.nan_to_num(t)) * rng.standard_normal(t.size)
        survive = rng.random(t.size) < 1.0 / (1.0 + (np.nan_to_num(t) / scan.dropout_range_m) ** 2)
        ok = np.isfinite(t) & (t > 0.0) & (t < scan.max_range_m) & survive
        # dust and rain: a return from the air, 20-90 % of the way to the surface
        is_dust = ok & (rng.random(t.size) < spec.dust_fraction)
        t = np.where(is_dust, t * rng.uniform(0.2, 0.9, t.size), t)
        dust += int(np.count_nonzero(is_dust))
        out.append(o[None, :] + t[ok, None] * d[ok])
    pts = np.concatenate(out)
    return PileScan(spec, pts, truth_of(spec), dust)


# --- writing -------------------------------------------------------------------------------------


def write_scan(scan: PileScan | np.ndarray, path) -> Path:
    """Write the points in the format the suffix names (every suffix `read_cloud` reads)."""
    pts = scan.points if isinstance(scan, PileScan) else np.asarray(scan, dtype=float)
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in _WRITERS:
        raise PileGenError(f"{p}: cannot write suffix {p.suffix or '(none)'!r}; use one of "
                           f"{', '.join(sorted(_WRITERS))}")
    p.parent.mkdir(parents=True, exist_ok=True)
    _WRITERS[suffix](pts, p)
    return p


def _write_ply(pts, p):
    from planner.sample_pile import write_ply

    write_ply(pts, p)


def _write_text(pts, p):
    delim = "," if p.suffix.lower() == ".csv" else " "
    np.savetxt(p, pts, fmt="%.5f", delimiter=delim, header=delim.join("xyz"), comments="")


def _write_pcd(pts, p):
    from pypcd4 import Encoding, PointCloud

    PointCloud.from_xyz_points(pts.astype(np.float32)).save(p, encoding=Encoding.BINARY)


def _write_las(pts, p):
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.offsets = np.floor(pts.min(axis=0))
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.write(str(p))


_WRITERS = {
    ".ply": _write_ply,
    ".npy": lambda pts, p: np.save(p, pts),
    ".npz": lambda pts, p: np.savez_compressed(p, points=pts),
    ".xyz": _write_text, ".csv": _write_text, ".txt": _write_text,
    ".pcd": _write_pcd,
    ".las": _write_las, ".laz": _write_las,
}


def describe(scan: PileScan) -> str:
    """One line about a generated pile for the command line."""
    s, t = scan.spec, scan.truth
    return (f"pile {s.seed}: {scan.points.shape[0]} points ({scan.dust_points} dust), toe y = "
            f"{t.toe_y_m:.3f} m z = {t.toe_z_m:.3f} m, face {t.face_deg:.1f} deg, crest z = "
            f"{t.crest_z_m:.2f} m, {len(s.boulders)} boulder(s), ground pitch {s.pitch_deg:+.1f} deg "
            f"roll {s.roll_deg:+.1f} deg")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m planner.pile_gen", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--out", required=True, metavar="FILE")
    args = ap.parse_args(argv)
    scan = generate_scan(pile_spec(args.seed))
    write_scan(scan, args.out)
    print(describe(scan))
    return 0


if __name__ == "__main__":
    sys.exit(main())
