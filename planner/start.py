"""Start pose of the dig: the toe of the pile (the paper's "mining initialisation"), found in the data.

The toe is estimated where the cloud has points, in a band about the dig plane, never from the
polynomial fit outside (or at the edge of) the data: a degree-5 section ripples on flat ground and
steepens where the fit is least constrained, and an edge ripple taken for the face put the start
more than 1 m short of the real toe on about 1 scan in 4. The estimate:

1. the points within ``band_m`` of the plane x = plane_x_m (widened if there are too few) are
   binned along y; each bin's **median** height is the profile (a dust or rain return above the
   surface, a few percent of the points, does not move a median);
2. the lower part of the profile (up to ``FACE_FRACTION`` of the pile's height in the data, so
   the crest's rounding and the top do not count) is fitted by a **hinge**: the ground line
   z = a + b (y - y_t) before the toe y_t, the face line of slope b + m after it. The hinge is
   searched over y_t with linear least squares inside and Huber weights (re-weighted twice), so a
   boulder on the face or a ripple of the ground pulls it little; the ground's own slope b is
   fitted, so ground tilt does not bias the toe;
3. the toe's uncertainty ``sigma_m`` combines the half-width of the y_t interval whose residual
   sum of squares lies within one residual variance of the best (the 68 % likelihood-ratio
   interval), the residual scale turned into y at the crossing (ripple of the ground, noise, a
   boulder: dz / (face slope - ground slope)), and how far the toe moves when the face is fitted
   to FACE_FRACTION_SPREAD of the height instead (a curved face, a boulder).

The toe (y_t, ground height a) is where the face's tangent plane meets the ground, the definition
of `planner.pile_gen`'s truth. The teeth start there, on the ground, or on the fitted surface if
that lies above the ground at the toe. With only a Surface (no points), the same estimate runs on
the section sampled over the surface's own support (the cropped cloud's y extent it was fitted on).

On the real rig the encoders report the pose the dipper is in; such a fixed start (rig
`dig.start = "fixed"` or `hil plan --start Y,Z`) is accepted only within `dig.toe_tolerance_m` of
the toe, because a dig that starts elsewhere is not the dig the planner's constraints describe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter
from scipy.stats import binned_statistic

from planner.errors import UserError
from planner.geometry import Geometry
from planner.resistance import Section

FACE_FRACTION = 0.6  # [X] the hinge is fitted below 60 % of the pile's height in the data
FACE_FRACTION_SPREAD = (0.4, 0.8)  # [X] ... and below these for the toe's uncertainty
MIN_FACE_HEIGHT_M = 0.15  # [X] a profile that rises less than this is no pile face
BAND_M = 0.2  # [X] half width of the band of points about the dig plane
BAND_MAX_M = 0.6  # ... widened up to this when the band holds too few points
MIN_BAND_POINTS = 200
BIN_M = 0.025  # [X] bin length along y of the profile
MIN_BIN_POINTS = 3
MIN_GROUND_BINS = 4  # bins of ground before the toe needed to fit the ground line (10 cm)
MIN_FACE_BINS = 3
CANDIDATE_STEP_M = 0.005  # hinge positions tried
MAX_GROUND_SLOPE = math.tan(math.radians(10.0))  # a steeper "ground" is no ground
MIN_FACE_SLOPE = math.tan(math.radians(15.0))  # a flatter "face" is no face
HUBER_K = 1.5  # Huber threshold in robust standard deviations
SECTION_EDGE_M = 0.15  # [X] a bare surface's section is not trusted this near its support's ends


class StartPoseError(UserError, ValueError):
    """No toe in the data or in reach, or a fixed start pose away from the toe (the message says why)."""


@dataclass(frozen=True)
class Toe:
    """The toe in the dig plane, estimated from the data."""

    y_m: float
    z_m: float  # ground height at the toe
    sigma_m: float  # 1-sigma uncertainty of y_m (68 % interval half-width)
    ground_slope: float  # dz/dy of the ground line before the toe
    face_deg: float  # angle of the fitted face line above horizontal
    source: str  # "points" (the cloud) or "surface" (the section over its support)
    points: int  # points in the band (0 for "surface")
    band_m: float  # half width of the band used


@dataclass(frozen=True)
class StartPose:
    y_m: float
    z_m: float
    source: str  # "toe" or "fixed"
    toe_y_m: float
    toe_z_m: float
    distance_to_toe_m: float
    toe: Toe | None = None


def profile_of_points(points: np.ndarray, plane_x_m: float) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Median height per BIN_M bin along y of the points in a band about x = plane_x_m.

    Returns (bin centres, median z, band half width, points in the band); bins with fewer than
    MIN_BIN_POINTS points are dropped."""
    P = np.asarray(points, dtype=float)
    dx = np.abs(P[:, 0] - plane_x_m)
    band = BAND_M
    sel = dx <= band
    while np.count_nonzero(sel) < MIN_BAND_POINTS and band < BAND_MAX_M:
        band = min(band * 1.5, BAND_MAX_M)
        sel = dx <= band
    n = int(np.count_nonzero(sel))
    if n < MIN_BAND_POINTS:
        raise StartPoseError(
            f"only {n} point(s) within {band:g} m of the dig plane x = {plane_x_m:g} m: too few to "
            f"find the toe (is the dig plane, rig dig.plane_x_m, inside the scanned part of the pile?)")
    y, z = P[sel, 1], P[sel, 2]
    lo = math.floor(y.min() / BIN_M) * BIN_M
    edges = np.arange(lo, y.max() + BIN_M, BIN_M)
    if edges.size < 2:
        edges = np.array([lo, lo + BIN_M])
    med, _, _ = binned_statistic(y, z, "median", bins=edges)
    cnt, _, _ = binned_statistic(y, z, "count", bins=edges)
    # the points' own median y, not the bin centre: scan lines fill a bin unevenly, and on a
    # steep face 1 cm of y is 2-4 cm of height
    med_y, _, _ = binned_statistic(y, y, "median", bins=edges)
    keep = cnt >= MIN_BIN_POINTS
    return med_y[keep], med[keep], band, n


def _hinge_sse(yb, zb, w, cand):
    """Weighted least squares of z = a + b (y - y_t) + m max(0, y - y_t) for each candidate y_t
    (yb ascending). Returns (sse (C,), coefficients (C, 3)); a singular candidate gets sse = inf.

    The normal equations come from prefix sums of w, w y, w y^2, w z, w y z (the hinge column is
    the part of d = y - y_t past the toe), so each candidate costs O(1), not O(bins)."""
    def suffix(v):  # suffix[k] = sum of v[k:], with suffix[n] = 0
        return np.concatenate((np.cumsum(v[::-1])[::-1], [0.0]))

    W, Wy, Wyy = suffix(w), suffix(w * yb), suffix(w * yb * yb)
    Wz, Wyz = suffix(w * zb), suffix(w * yb * zb)
    Wzz = float(np.sum(w * zb * zb))
    k = np.searchsorted(yb, cand, side="right")  # first bin past the toe
    t = cand
    s0, s1, s2 = W[0], Wy[0] - t * W[0], Wyy[0] - 2 * t * Wy[0] + t * t * W[0]
    h1 = Wy[k] - t * W[k]  # sum w h
    h2 = Wyy[k] - 2 * t * Wy[k] + t * t * W[k]  # sum w h^2 = sum w d h
    A = np.empty((cand.size, 3, 3))
    A[:, 0, 0], A[:, 0, 1], A[:, 0, 2] = s0, s1, h1
    A[:, 1, 1], A[:, 1, 2], A[:, 2, 2] = s2, h2, h2
    A[:, 1, 0], A[:, 2, 0], A[:, 2, 1] = A[:, 0, 1], A[:, 0, 2], A[:, 1, 2]
    rhs = np.stack([np.full_like(t, Wz[0]), Wyz[0] - t * Wz[0], Wyz[k] - t * Wz[k]], axis=-1)
    ok = np.abs(np.linalg.det(A)) > 1e-12
    beta = np.zeros((cand.size, 3))
    beta[ok] = np.linalg.solve(A[ok], rhs[ok][..., None])[..., 0]
    sse = np.where(ok, np.maximum(Wzz - np.einsum("ci,ci->c", beta, rhs), 0.0), np.inf)
    return sse, beta


def toe_from_profile(yb: np.ndarray, zb: np.ndarray, plane_x_m: float, source: str,
                     n_points: int = 0, band_m: float = 0.0) -> Toe:
    """The hinge fit of a profile (bin y, median heights zb); see the module docstring."""
    where = f"in the dig plane x = {plane_x_m:g} m"
    if yb.size < MIN_GROUND_BINS + MIN_FACE_BINS:
        raise StartPoseError(f"the cloud {where} covers only {yb.size} bin(s) of {BIN_M * 100:g} cm "
                             "along y: too little to find the toe")
    smooth = median_filter(zb, size=5, mode="nearest")
    z_lo, z_hi = float(np.percentile(smooth, 5)), float(np.percentile(smooth, 95))
    rise = z_hi - z_lo
    if rise < MIN_FACE_HEIGHT_M:
        raise StartPoseError(
            f"no pile face {where}: the surface rises only {rise:.3f} m between y = {yb[0]:.2f} and "
            f"{yb[-1]:.2f} m (pile too low, or too far for the scan)")

    def lower_part(fraction: float) -> int:
        above = np.flatnonzero(smooth > z_lo + fraction * rise)
        return (int(above[0]) if above.size else yb.size - 1) + 1

    n = lower_part(FACE_FRACTION)  # the face above 60 % is left out: the crest's rounding is no face
    if n < MIN_GROUND_BINS + MIN_FACE_BINS:
        raise StartPoseError(
            f"the cloud {where} starts on the face of the pile (it is already {smooth[0] - z_lo:.2f} m "
            f"up at y = {yb[0]:.2f} m, the first points): no ground before the toe in the data; the "
            "toe is closer to the machine than the scan or the crop box (rig surface.crop_y_m)")
    y_t, a, b, face_slope, stat, scale, first = _hinge_fit(yb[:n], zb[:n])
    if face_slope < MIN_FACE_SLOPE or abs(b) > MAX_GROUND_SLOPE:
        raise StartPoseError(
            f"no toe {where}: the best ground-and-face fit has a ground slope of "
            f"{math.degrees(math.atan(b)):.1f} deg and a face of {math.degrees(math.atan(face_slope)):.1f} deg "
            "(a toe needs ground within 10 deg of level and a face steeper than 15 deg)")
    if first:
        raise StartPoseError(
            f"the cloud {where} starts at the foot of the face (y = {yb[0]:.2f} m): too little ground "
            "before the toe in the data to place it; the toe is closer to the machine than the scan "
            "or the crop box (rig surface.crop_y_m)")
    # how far the toe moves with the part of the face fitted (a curved face, a boulder)
    others = [_hinge_fit(yb[:m], zb[:m])[0] for m in {lower_part(f) for f in FACE_FRACTION_SPREAD}
              if m >= MIN_GROUND_BINS + MIN_FACE_BINS and m != n]
    spread = float(np.max(np.abs(np.asarray(others) - y_t))) if others else 0.0
    # a height error dz (ground ripple, noise, a boulder) moves the crossing of the two lines by
    # dz / (face slope - ground slope)
    sigma = math.sqrt(stat ** 2 + (scale / (face_slope - b)) ** 2 + spread ** 2)
    return Toe(y_t, a, sigma, b, math.degrees(math.atan(face_slope)), source, n_points, band_m)


def _hinge_fit(yb, zb):
    """Best hinge of the profile: (y_t, a, ground slope b, face slope, statistical half-width,
    robust residual scale, whether y_t is the first candidate)."""
    cand = np.arange(yb[MIN_GROUND_BINS - 1], yb[-MIN_FACE_BINS] + 1e-9, CANDIDATE_STEP_M)
    w = np.ones_like(zb)
    for _ in range(3):  # least squares, then two Huber re-weightings
        sse, beta = _hinge_sse(yb, zb, w, cand)
        i = int(np.argmin(sse))
        d = yb - cand[i]
        r = zb - (beta[i, 0] + beta[i, 1] * d + beta[i, 2] * np.maximum(d, 0.0))
        scale = max(1.4826 * float(np.median(np.abs(r))), 1e-3)
        w = np.minimum(1.0, HUBER_K * scale / np.maximum(np.abs(r), 1e-12))
    a, b, m = (float(v) for v in beta[i])
    # the 68 % likelihood-ratio interval: candidates whose sum of squares is within one residual
    # variance of the best
    var = float(sse[i]) / max(yb.size - 4, 1)
    inside = sse <= sse[i] + var
    lo, hi = i, i
    while lo > 0 and inside[lo - 1]:
        lo -= 1
    while hi < cand.size - 1 and inside[hi + 1]:
        hi += 1
    stat = max(0.5 * float(cand[hi] - cand[lo]), CANDIDATE_STEP_M)
    return float(cand[i]), a, b, b + m, stat, scale, i == 0


def toe_from_points(points: np.ndarray, plane_x_m: float) -> Toe:
    """The toe from the (cropped) cloud's points about the dig plane."""
    yb, zb, band, n = profile_of_points(points, plane_x_m)
    return toe_from_profile(yb, zb, plane_x_m, "points", n, band)


def toe_from_section(section: Section, y_range_m: tuple[float, float]) -> Toe:
    """The toe of a fitted section sampled over y_range_m (the data's support, never beyond),
    less SECTION_EDGE_M at each end, where the fit is least constrained and ripples most."""
    yb = np.arange(y_range_m[0] + SECTION_EDGE_M, y_range_m[1] - SECTION_EDGE_M, BIN_M)
    return toe_from_profile(yb, np.asarray(section.height_m(yb), dtype=float), section.plane_x_m, "surface")


def check_toe_in_reach(toe: Toe, geo: Geometry, reach_m: float) -> None:
    """The toe must lie in front of the crowd shaft and within the teeth's reach at its height."""
    dz = toe.z_m - geo.O_z_m
    if reach_m <= abs(dz):
        raise StartPoseError(f"the dipper cannot reach the ground: reach {reach_m:.2f} m from the "
                             f"crowd shaft, which is {-dz:.2f} m above the toe")
    y_far = geo.O_y_m + math.sqrt(reach_m ** 2 - dz * dz)
    if toe.y_m > y_far:
        raise StartPoseError(
            f"the toe of the pile at y = {toe.y_m:.2f} m is beyond the dipper's reach: the teeth reach "
            f"y = {y_far:.2f} m at the toe's height (r_a + L_d = {reach_m:.2f} m from the crowd shaft "
            f"at y = {geo.O_y_m:.2f} m); move the machine {toe.y_m - y_far + 0.3:.1f} m or more closer")
    if toe.y_m < geo.O_y_m:
        raise StartPoseError(
            f"the toe of the pile lies at y = {toe.y_m:.2f} m, behind the crowd shaft at y = "
            f"{geo.O_y_m:.2f} m: the pile is too close to the shovel to dig")


def start_pose(section: Section, geo: Geometry, reach_m: float, fixed_yz_m=None,
               tolerance_m: float = 0.1, *, toe: Toe | None = None,
               y_range_m: tuple[float, float] | None = None) -> StartPose:
    """The toe (from `toe`, else the section over y_range_m), or a fixed pose checked against it
    (StartPoseError if farther than tolerance)."""
    if toe is None:
        if y_range_m is None:
            raise ValueError("start_pose needs the toe from the points or the section's y range")
        toe = toe_from_section(section, y_range_m)
    check_toe_in_reach(toe, geo, reach_m)
    toe_y = toe.y_m
    toe_z = max(toe.z_m, float(section.height_m(toe_y)))  # on the surface if it is above the ground
    if fixed_yz_m is None:
        return StartPose(toe_y, toe_z, "toe", toe_y, toe_z, 0.0, toe)
    y, z = float(fixed_yz_m[0]), float(fixed_yz_m[1])
    if not (math.isfinite(y) and math.isfinite(z)):
        raise StartPoseError(f"start pose (y={y} m, z={z} m): the coordinates must be finite numbers")
    d = math.hypot(y - toe_y, z - toe_z)
    if d > tolerance_m:
        raise StartPoseError(
            f"start pose (y={y:.3f} m, z={z:.3f} m) is {d:.3f} m from the toe of the pile at "
            f"(y={toe_y:.3f} m, z={toe_z:.3f} m), more than dig.toe_tolerance_m = {tolerance_m:g} m: "
            "move the dipper to the toe (the paper's mining initialisation pose) or start from the toe")
    return StartPose(y, z, "fixed", toe_y, toe_z, d, toe)
