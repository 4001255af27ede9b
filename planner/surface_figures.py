"""Figures of the surface fit in the style of the paper: Fig. 9 (the PRS surface and the absolute
residual at each point, one row per k) and Fig. 10 (R^2 and fit time against k).

Matplotlib is used through `Figure` objects with the Agg canvas only (no pyplot state, no display).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from planner.prs import GridResult

PLOT_POINTS = 6000  # points drawn per residual panel (a fixed random subset; the fit uses all)


def _subset(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.sort(np.random.default_rng(seed).choice(len(points), n, replace=False))]


def fig9(points: np.ndarray, grid: GridResult, path, title: str = "") -> Path:
    """Fig. 9: for each k of the grid, the fitted surface (left) and |z - f_s(x, y)| at the points
    (right). Returns the PNG path."""
    path = Path(path)
    fits = grid.fits
    fig = Figure(figsize=(10.5, 3.3 * len(fits)), layout="constrained")
    FigureCanvasAgg(fig)
    lo, hi = points.min(axis=0), points.max(axis=0)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 60), np.linspace(lo[1], hi[1], 60))
    sub = _subset(points, PLOT_POINTS)
    res_max = max(float(np.abs(sub[:, 2] - f.surface(sub[:, 0], sub[:, 1])).max()) for f in fits)
    zlim = (lo[2] - 0.1 * (hi[2] - lo[2]), hi[2] + 0.1 * (hi[2] - lo[2]))
    letters = "abcdefghijklmnopqrstuvwxyz"
    for row, f in enumerate(fits):
        ax = fig.add_subplot(len(fits), 2, 2 * row + 1, projection="3d")
        gz = np.clip(f.surface(gx, gy), *zlim)  # a runaway high-k edge must not flatten the plot
        ax.plot_surface(gx, gy, gz, cmap="viridis", linewidth=0, antialiased=False, rcount=60, ccount=60)
        ax.set_zlim(*zlim)
        ax.set_title(f"({letters[2 * row % 26]}) PRS surface, k = {f.k}  (R² {f.r2:.4f})", fontsize=9)
        _axes3d(ax)
        ax = fig.add_subplot(len(fits), 2, 2 * row + 2, projection="3d")
        r = np.abs(sub[:, 2] - f.surface(sub[:, 0], sub[:, 1]))
        sc = ax.scatter(sub[:, 0], sub[:, 1], sub[:, 2], c=r, s=1.5, cmap="inferno_r", vmin=0.0,
                        vmax=res_max, linewidths=0)
        ax.set_zlim(*zlim)
        ax.set_title(f"({letters[(2 * row + 1) % 26]}) absolute residual, k = {f.k}  "
                     f"(RMSE {1e3 * f.rmse_m:.0f} mm)", fontsize=9)
        _axes3d(ax)
        fig.colorbar(sc, ax=ax, shrink=0.7, label="|z - f_s| / m")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=90)
    return path


def _axes3d(ax) -> None:
    ax.set_xlabel("x / m", fontsize=8)
    ax.set_ylabel("y / m", fontsize=8)
    ax.set_zlabel("z / m", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.view_init(elev=28, azim=-128)


def fig10(grid: GridResult, path, title: str = "") -> Path:
    """Fig. 10: R^2 (all points and hold-out) and fit time against k; the chosen k marked."""
    path = Path(path)
    ks = np.array([f.k for f in grid.fits])
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(ks, [f.r2 for f in grid.fits], "o-", color="tab:blue", label="R² (all points)")
    ax.plot(ks, [f.holdout_r2 for f in grid.fits], "s--", color="tab:cyan", label="R² (hold-out)")
    ax.axvline(grid.chosen_k, color="0.6", lw=1, ls=":")
    ax.set_xlabel("polynomial order k")
    ax.set_ylabel("R²", color="tab:blue")
    ax.set_xticks(ks)
    ax2 = ax.twinx()
    ax2.plot(ks, [1e3 * f.fit_time_s for f in grid.fits], "^-", color="tab:red", label="fit time")
    ax2.set_ylabel("fit time / ms", color="tab:red")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="center right", fontsize=8)
    ax.set_title(title or f"Grid search over k: chosen k = {grid.chosen_k}", fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def fig_coverage(cloud, path, title: str = "") -> Path:
    """The scan's coverage (planner.scans.PreparedCloud): the occupancy grid seen from above,
    holes shaded and outlined with their extent, the dig strip and the dig plane drawn over it."""
    from matplotlib.patches import Rectangle

    path = Path(path)
    cov = cloud.coverage
    fig = Figure(figsize=(8.0, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    shade = np.where(cov.occupied, 0.0, np.where(cov.labels > 0, 2.0, 1.0)).T  # (ny, nx) for imshow
    ax.imshow(shade, origin="lower", extent=(*cov.x_m, *cov.y_m), cmap="Greys", vmin=0, vmax=2.5,
              interpolation="nearest", aspect="equal")
    for h in cov.holes:
        ax.add_patch(Rectangle((h.x_m[0], h.y_m[0]), h.x_m[1] - h.x_m[0], h.y_m[1] - h.y_m[0],
                               fill=False, edgecolor="tab:red", linewidth=1.2))
        ax.annotate(f"{h.area_m2:.2f} m²", (h.x_m[1], h.y_m[1]), fontsize=7, color="tab:red")
    dx, dy = cloud.dig_x_m, cloud.dig_y_m
    ax.add_patch(Rectangle((dx[0], dy[0]), dx[1] - dx[0], dy[1] - dy[0], fill=False,
                           edgecolor="tab:blue", linestyle="--", linewidth=1.2, label="dig strip"))
    ax.axvline(0.5 * (dx[0] + dx[1]), color="tab:blue", linewidth=0.8, label="dig plane")
    ax.set_xlabel("x (m, lateral)")
    ax.set_ylabel("y (m, forward)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or f"coverage: {cov.occupied_fraction:.1%} of {cov.cell_m:g} m cells, "
                          f"{len(cov.holes)} hole(s) (grey: empty, dark: hole)", fontsize=9)
    fig.savefig(path, dpi=110)
    return path
