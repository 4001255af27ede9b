"""PRS surface fit: fit time at 10k, 100k and 1M points (k = 6) against plain numpy.linalg.lstsq
on the monomial basis, both solvers of `planner.prs`, the grid search on the sample pile, and the
numerical reasons for the solver (condition numbers, Eq. 5 taken literally)."""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import threadpool_limits

from hil.rig import load_rig
from planner import prs
from planner.cloud import crop_to_rig, load_sample_pile


def _median_p99(f, n):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.percentile(ts, 99))


def _cloud(base: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """n points drawn from the sample pile with 1 cm jitter (its distribution, any size)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(base), n)
    return base[idx] + 0.01 * rng.standard_normal((n, 3))


def _lstsq_raw(pts, k):
    """The baseline: Eq. 3's monomial design on raw coordinates, numpy.linalg.lstsq (SVD)."""
    D = prs.tensor_design(pts[:, 0], pts[:, 1], k, basis="monomial")
    return np.linalg.lstsq(D, pts[:, 2], rcond=None)[0]


def _lstsq_raw_1thread(pts, k):
    with threadpool_limits(limits=1, user_api="blas"):
        return _lstsq_raw(pts, k)


def run(quick: bool = False) -> str:
    rig = load_rig()
    sp = rig.surface
    pile = crop_to_rig(load_sample_pile(), sp, "sample pile")
    reps = 3 if quick else 10
    sizes = (10_000, 100_000) if quick else (10_000, 100_000, 1_000_000)
    k = 6
    lines = [
        "## PRS surface fit (`planner.prs`)",
        "",
        f"Clouds drawn from the cropped sample pile ({len(pile)} points) with 1 cm jitter; k = {k} "
        f"({k * k} terms); median and p99 of {reps} runs each, all in this run. `fit_surface` times "
        "everything it does: the fit on 80 % of the points, the hold-out R² on the other 20 %, the fit "
        "on all points and R²/RMSE. The baseline builds Eq. 3's monomial design on raw coordinates and "
        "calls `numpy.linalg.lstsq` (one fit, no hold-out), once with numpy's default BLAS threads and once "
        "limited to one thread like `fit_surface`; the ratio is taken against the faster of the two.",
        "",
        "| points | fit_surface gram (auto) | fit_surface gram, no hold-out | fit_surface qr | lstsq baseline | lstsq baseline, 1 thread | baseline / gram |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    summary = {}
    for n in sizes:
        pts = _cloud(pile, n, seed=n)
        g = _median_p99(lambda pts=pts: prs.fit_surface(pts, k, method="gram"), reps)
        g0 = _median_p99(lambda pts=pts: prs.fit_surface(pts, k, holdout_fraction=0.0, method="gram"), reps)
        q = _median_p99(lambda pts=pts: prs.fit_surface(pts, k, method="qr"), reps)
        b_mt = _median_p99(lambda pts=pts: _lstsq_raw(pts, k), reps)
        b_1 = _median_p99(lambda pts=pts: _lstsq_raw_1thread(pts, k), reps)
        b = min(b_mt, b_1)
        summary[n] = (g, b)
        lines.append(f"| {n:,} | {1e3 * g[0]:.1f} ms (p99 {1e3 * g[1]:.1f}) | {1e3 * g0[0]:.1f} ms | "
                     f"{1e3 * q[0]:.1f} ms (p99 {1e3 * q[1]:.1f}) | {1e3 * b_mt[0]:.1f} ms (p99 {1e3 * b_mt[1]:.1f}) | "
                     f"{1e3 * b_1[0]:.1f} ms (p99 {1e3 * b_1[1]:.1f}) | "
                     f"{b[0] / g[0]:.1f}x |")
    n_big = sizes[-1]
    g, b = summary[n_big]
    lines += ["", f"At {n_big:,} points: fit_surface {1e3 * g[0]:.0f} ms against the lstsq baseline's "
              f"{1e3 * b[0]:.0f} ms (the faster baseline), {b[0] / g[0]:.1f}x faster (target: <= 500 ms and >= 3x at 1M)."]

    # grid search on the sample pile itself
    gt = _median_p99(lambda: prs.grid_search(pile, sp.k_grid, sp.holdout_fraction, sp.r2_gain_min), reps)
    grid = prs.grid_search(pile, sp.k_grid, sp.holdout_fraction, sp.r2_gain_min)
    lines += ["", f"### Grid search on the sample pile ({len(pile)} points, k in {list(sp.k_grid)})", "",
              f"Whole grid: median {1e3 * gt[0]:.0f} ms (p99 {1e3 * gt[1]:.0f} ms) over {reps} runs. "
              f"Chosen k = {grid.chosen_k} ({grid.rule}).", "",
              "| k | terms | R² | hold-out R² | RMSE mm | fit ms | cond(D) Legendre, scaled | cond(D) monomial, scaled | cond(D) monomial, raw |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    sub = pile[:: max(1, len(pile) // 20000)]
    x_c, x_s, y_c, y_s = prs.scaling(pile)
    u, w = (sub[:, 0] - x_c) / x_s, (sub[:, 1] - y_c) / y_s
    for f in grid.fits:
        c_leg = np.linalg.cond(prs.tensor_design(u, w, f.k))
        c_mon = np.linalg.cond(prs.tensor_design(u, w, f.k, basis="monomial"))
        c_raw = np.linalg.cond(prs.tensor_design(sub[:, 0], sub[:, 1], f.k, basis="monomial"))
        lines.append(f"| {f.k} | {f.terms} | {f.r2:.5f} | {f.holdout_r2:.5f} | {1e3 * f.rmse_m:.1f} | "
                     f"{1e3 * f.fit_time_s:.1f} | {c_leg:.3g} | {c_mon:.3g} | {c_raw:.3g} |")

    # Eq. 5 taken literally on raw coordinates, against the fit, at k = 10
    kk = 10
    ref = grid.fit(kk).surface
    D = prs.tensor_design(pile[:, 0], pile[:, 1], kk, basis="monomial")
    gx, gy = np.meshgrid(np.linspace(*sp.crop_x_m, 40), np.linspace(*sp.crop_y_m, 40))
    with np.errstate(all="ignore"):
        try:
            beta5 = (np.linalg.inv(D.T @ D) @ (D.T @ pile[:, 2])).reshape(kk, kk)
            z5 = np.polynomial.polynomial.polyval2d(gx, gy, beta5)
            err5 = f"{np.nanmax(np.abs(z5 - ref(gx, gy))):.3g} m"
        except np.linalg.LinAlgError as exc:
            err5 = f"fails ({exc})"
        betal = np.linalg.lstsq(D, pile[:, 2], rcond=None)[0].reshape(kk, kk)
        errl = np.max(np.abs(np.polynomial.polynomial.polyval2d(gx, gy, betal) - ref(gx, gy)))
    lines += ["", f"Eq. 5 literally (inv(DᵀD) Dᵀz, raw coordinates, k = {kk}) differs from the fit by up to "
              f"{err5} over the crop box; SVD lstsq on the same raw design by {errl:.3g} m."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover
    print(run(quick=True))
