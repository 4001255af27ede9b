"""Boulders where the scan shows them, for the machine plant.

The PRS surface (Eq. 2) the plant digs is smooth: it fits the pile's shape and averages a
boulder's bump away. The scan itself still shows it. `boulders_from_scan` looks at the returns
within half a dipper width of the dig plane (the band the dipper cuts) and finds the bumps that
stand out of the pile's own shape:

1. dust: returns more than 0.4 m above the running median along y are dropped (a bump is lower);
2. reference: every 0.05 m along y, a robust least-squares fit over `boulder_scan_window_m`
   (0.8 m) of ``a + b dy + c dy^2 + d dx + e dx dy`` (dy along the face, dx across the band: the
   toe's curvature in plan and the face's easing to the flanks move the surface across the band
   by more than a bump's height on a steep face), with the best of one hinge ``max(dy - k, 0)``
   added or not (the toe and the crest are kinks: a parabola over them leaves residuals of
   4-6 cm beside the toe and at the crest, which is what the previous detector reported as
   boulders). Returns more than max(height, 3 sigma) above the fit, or far below it, are
   dropped and the fit repeated (four passes; sigma from the median absolute deviation), so a
   bump does not lift its own reference;
3. a window whose data do not reach both sides (the near and far edge of the scan) gives no
   reference: a fit there extrapolates;
4. score: in cells of one step (0.05 m) along y by a quarter of the band across it (a bump is
   peaked across the band too), the *median* residual
   of the returns (a dust return or a noise tail does not move a median; a bump lifts all of its
   returns), less what the median's own noise can give (3 x 1.25 sigma / sqrt(n));
5. a boulder is two or more neighbouring 0.05 m steps whose best cell scores above
   `boulder_scan_height_m` (0.04 m); it is put at the highest score, its top on the scan there,
   its centre one radius below the top, the radius half the bump's extent along y or its height,
   whichever is larger (a rock on a muck pile shows at most its upper half; at least
   `[plant] boulder_radius_m`, at most MAX_RADIUS_M).

Measured on the pile generator's corpus (planner.pile_gen: it knows where it planted each
boulder), `benchmarks/bench_boulders.py`, on 51 piles it was not tuned on: no boulder reported
on the 26 without one (plain, 5 % dust, 6 % of the rays, a 72 deg curved face; the previous
detector reported 46 on 16 of them), 18 of 20 boulders of 0.15 m and more found within 0.08 m
along y, 21 of 25 of 0.10 m and more. Low, wide mounds (radius above about 0.22 m) are what it
misses: the window's fit takes part of them for the pile's shape.

`hil run`, `hil demo`, the emulated PLC and campaigns pass what this finds to the plant through
the FMU's `scan_boulder_*` parameters (`[plant] boulders_from_scan`, on by default).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from fmu.variables import MAX_SCAN_BOULDERS

STEP_M = 0.05  # spacing of the reference fits along y
CELL_HALF_M = 0.05  # no step closer than this to the first or last return
STRIPS = 4  # score cells across the band
MIN_CELL_RETURNS = 6  # fewer returns in a cell give no score
MIN_STEPS = 2  # a bump shorter than this many steps along y is not a boulder
DUST_ABOVE_M = 0.4  # returns this far above the running median are dust
K_SIGMA = 3.0
PASSES = 4
MAX_RADIUS_M = 0.3


@dataclass(frozen=True)
class ScanBoulder:
    """A boulder the scan shows, in the dig plane: centre (y, z), radius, and how far its top
    stands above the pile's shape there (m)."""

    y_m: float
    z_m: float
    radius_m: float
    height_m: float
    source: str = "scan"

    def to_dict(self) -> dict:
        return asdict(self)


def boulders_from_scan(points: np.ndarray, rig) -> list[ScanBoulder]:
    """The boulders the scan `points` (N, 3: x, y, z in the machine frame) shows in the dig
    plane x = rig.dig.plane_x_m, the highest bump first, at most MAX_SCAN_BOULDERS. Returns []
    when `[plant] boulders_from_scan` is false (see the module docstring for the method)."""
    pl = rig.plant
    if not pl.boulders_from_scan:
        return []
    width = rig.material.dipper_width_m
    pts = np.asarray(points, dtype=float)
    pts = pts[np.abs(pts[:, 0] - rig.dig.plane_x_m) <= 0.5 * width]
    if len(pts) < 50:
        return []
    pts = pts[np.argsort(pts[:, 1], kind="stable")]
    x, y, z = pts[:, 0] - rig.dig.plane_x_m, pts[:, 1], pts[:, 2]
    half = 0.5 * pl.boulder_scan_window_m
    thr = pl.boulder_scan_height_m
    # 1. dust
    g = np.arange(y[0], y[-1] + STEP_M, STEP_M)
    ga, gb = np.searchsorted(y, g - half), np.searchsorted(y, g + half)
    med = np.array([np.median(z[a:b]) for a, b in zip(ga, gb)])  # a window always holds its own step
    keep = z - np.interp(y, g, med) < DUST_ABOVE_M
    x, y, z = x[keep], y[keep], z[keep]
    steps = np.arange(y[0] + CELL_HALF_M, y[-1] - CELL_HALF_M, STEP_M)
    if not len(steps):
        return []
    # 2-3. the reference and each return's residual from the fit of its nearest step
    own = np.clip(np.rint((y - steps[0]) / STEP_M).astype(int), 0, len(steps) - 1)
    residual = np.full(len(z), np.nan)
    sigma = np.full(len(steps), np.nan)
    for c, yc in enumerate(steps):
        a, b = np.searchsorted(y, yc - half), np.searchsorted(y, yc + half)
        dy = y[a:b] - yc
        if b - a < 30 or np.mean(dy < -0.5 * half) < 0.1 or np.mean(dy > 0.5 * half) < 0.1:
            continue
        fit = _robust_residuals(dy, x[a:b], z[a:b], half, thr)
        if fit is None:
            continue
        r, sigma[c] = fit
        mine = own[a:b] == c
        residual[a:b][mine] = r[mine]
    # 4. score per step: the best cell across the band
    strip = np.clip(((x + 0.5 * width) / width * STRIPS).astype(int), 0, STRIPS - 1)
    score = np.full(len(steps), -np.inf)
    top_z = np.full(len(steps), np.nan)
    cell_of = own * STRIPS + strip
    for c in np.flatnonzero(np.isfinite(sigma)):
        for s in range(STRIPS):
            m = (cell_of == c * STRIPS + s) & np.isfinite(residual)
            n = int(np.count_nonzero(m))
            if n < MIN_CELL_RETURNS:
                continue
            v = float(np.median(residual[m])) - max(0.0, K_SIGMA * 1.25 * sigma[c] / np.sqrt(n) - thr)
            if v > score[c]:
                score[c] = v
                top_z[c] = float(np.median(z[m]))
    # 5. runs of steps above the height
    hit = score > thr
    found = []
    for run in np.split(np.arange(len(steps)), np.flatnonzero(np.diff(hit.astype(int)) != 0) + 1):
        if not hit[run[0]] or len(run) < MIN_STEPS:
            continue
        top = run[int(np.argmax(score[run]))]
        # a rock shows at most its upper half: the radius is at least the bump's height
        radius = float(np.clip(max(0.5 * len(run) * STEP_M, score[top]), pl.boulder_radius_m, MAX_RADIUS_M))
        found.append(ScanBoulder(float(steps[top]), float(top_z[top]) - radius, radius, float(score[top])))
    found.sort(key=lambda b: -b.height_m)
    return found[:MAX_SCAN_BOULDERS]


def _robust_residuals(dy, dx, z, half, thr):
    """Residuals of z from the robust local fit (module docstring, step 2) and their sigma, or
    None when too few returns are left. The hinge's candidates are solved at once from the
    normal equations of the five-column base plus one column each."""
    n = len(dy)
    A = np.stack([np.ones(n), dy, dy * dy, dx, dx * dy], axis=1)
    ks = np.arange(-half + 0.1, half - 0.1 + 1e-9, 0.05)
    H = np.maximum(dy[:, None] - ks[None, :], 0.0)
    w = np.ones(n)
    cut = 0.2  # the first pass: a bump or a step of up to 0.2 m counts in full
    r, s = None, 0.0
    for _ in range(PASSES):
        Aw = A * w[:, None]
        G, b = Aw.T @ A, Aw.T @ z
        Hw = H * w[:, None]
        M = np.zeros((len(ks) + 1, 6, 6))
        M[:, :5, :5] = G
        M[0, 5, 5] = 1.0  # the model without a hinge: its sixth coefficient is 0
        M[1:, :5, 5] = M[1:, 5, :5] = (Aw.T @ H).T
        M[1:, 5, 5] = (Hw * H).sum(0)
        rhs = np.zeros((len(ks) + 1, 6))
        rhs[:, :5] = b
        rhs[1:, 5] = Hw.T @ z
        try:
            sol = np.linalg.solve(M, rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return None
        R = z[:, None] - A @ sol[:, :5].T - np.column_stack([np.zeros(n), H]) * sol[:, 5][None, :]
        # the model with the least truncated squared residual: a bump's returns count at most cut^2
        r = R[:, int(np.argmin(np.minimum(R * R, cut * cut).sum(0)))]
        inl = w > 0
        s = 1.4826 * float(np.median(np.abs(r[inl] - np.median(r[inl]))))
        cut = max(thr, K_SIGMA * s)
        w = ((r < cut) & (r > -2.0 * cut)).astype(float)
        if w.sum() < 12:
            return None
    return r, s
