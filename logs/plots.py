"""Figures of a run in the style of the paper: Fig. 14 (planned against actual motor speeds),
Fig. 15 (planned against actual hoist and crowd forces), Fig. 16 (several runs or planners
overlaid) and a histogram of the cycle lateness. PNG files via matplotlib's Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from logs import columns  # noqa: E402
from logs.columns import blocks, is_spilled, nan_extrema, percentile, pieces  # noqa: E402
from logs.reader import Recording  # noqa: E402

_PANELS_SPEED = (("hoist_speed_rpm", "(a) hoist motor speed", "speed / rpm"),
                 ("crowd_speed_rpm", "(b) crowd motor speed", "speed / rpm"))
_PANELS_FORCE = (("hoist_force_N", "(a) hoist force", "force / N"),
                 ("crowd_force_N", "(b) crowd force", "force / N"))


MAX_POINTS = 20_000  # per line: far more than a figure's pixels, far less than an hour at 1 kHz


def thin(t, y, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to about max_points for drawing: per bucket of samples its minimum and
    maximum, so peaks and spikes stay visible while a long run costs a bounded figure. Spilled
    columns are read a block at a time (blocks of whole buckets), to the same points."""
    n = len(t)
    if n <= max_points:
        return np.asarray(t[:]), np.asarray(y[:], dtype=np.float64) if is_spilled(y) else np.asarray(y)
    step = -(-n // (max_points // 2))
    m = (n // step) * step
    if not is_spilled(t, y):
        t, y = np.asarray(t), np.asarray(y)
        tt, yy = _buckets(t[:m], y[:m], step)
        return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])
    per_block = max(1, columns.BLOCK // step) * step
    parts = [_buckets(t[i0:i1], y[i0:i1], step) for i0, i1 in blocks(m, per_block)]
    parts.append((t[m:n], y[m:n]))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _buckets(t: np.ndarray, y: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Per bucket of `step` samples: (first t, last t) and (min y, max y), interleaved."""
    tb, yb = t.reshape(-1, step), y.reshape(-1, step).astype(np.float64)
    with np.errstate(invalid="ignore"):
        lo, hi = np.fmin.reduce(yb, axis=1), np.fmax.reduce(yb, axis=1)
    return np.column_stack([tb[:, 0], tb[:, -1]]).ravel(), np.column_stack([lo, hi]).ravel()


def _planned_vs_actual(rec: Recording, panels, title: str, path: Path) -> Path:
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 6), sharex=True)
    plan, fb = rec.plan, rec.feedback
    for ax, (name, sub, ylabel) in zip(axes, panels):
        if name in plan:
            ax.plot(*thin(plan["t_s"], plan[name]), "--", color="tab:blue", lw=1.4, label="planned")
        if name in fb:
            ax.plot(*thin(fb["t_s"], fb[name]), "-", color="tab:red", lw=1.0, label="actual")
        ax.set_title(sub, loc="left", fontsize=10)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
        else:
            ax.text(0.5, 0.5, f"no {name} recorded", ha="center", va="center", transform=ax.transAxes)
    axes[-1].set_xlabel("time / s")
    fig.suptitle(title + ("" if rec.intact else " (recording cut off)" if rec.truncated else " (recording damaged)"),
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig14_speeds(rec: Recording, path: str | Path) -> Path:
    """Fig. 14: planned against actual hoist and crowd motor speeds."""
    return _planned_vs_actual(rec, _PANELS_SPEED, "Planned and actual motor speeds", Path(path))


def fig15_forces(rec: Recording, path: str | Path) -> Path:
    """Fig. 15: theoretical (planned, Eq. 10) against actual hoist and crowd forces."""
    return _planned_vs_actual(rec, _PANELS_FORCE, "Planned and actual digging forces", Path(path))


def fig16_overlay(recs: list[Recording], path: str | Path, labels: list[str] | None = None) -> Path:
    """Fig. 16: actual (a) hoist and (b) crowd motor speed, (c) hoist and (d) crowd force of
    several runs on one time axis; each run's plan is drawn thin and dashed in the same colour."""
    labels = labels or [r.label for r in recs]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    panels = (("hoist_speed_rpm", "(a) hoist motor speed / rpm"), ("crowd_speed_rpm", "(b) crowd motor speed / rpm"),
              ("hoist_force_N", "(c) hoist force / N"), ("crowd_force_N", "(d) crowd force / N"))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (name, sub) in zip(axes.flat, panels):
        for i, (rec, label) in enumerate(zip(recs, labels)):
            c = colours[i % len(colours)]
            if name in rec.feedback:
                ax.plot(*thin(rec.feedback["t_s"], rec.feedback[name]), "-", color=c, lw=1.1,
                        label=label + ("" if rec.intact else " (cut off)" if rec.truncated else " (damaged)"))
            if name in rec.plan:
                ax.plot(*thin(rec.plan["t_s"], rec.plan[name]), "--", color=c, lw=0.7, alpha=0.6)
        ax.set_title(sub, loc="left", fontsize=10)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time / s")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle("Actual motor speeds and forces (dashed: planned)", fontsize=11)
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)
    return Path(path)


def timing_histogram(rec: Recording, path: str | Path, cycle_s: float | None = None) -> Path:
    """Histograms of the cycle lateness (ms) and of the work per cycle and the link's round
    trips, log count axes, p50/p99 and the cycle marked."""
    tm = rec.timing
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    panels = ((axes[0], "Cycle lateness", (("lateness_s", "lateness", "tab:gray"),)),
              (axes[1], "Work per cycle and link round trips",
               (("work_s", "work", "tab:gray"), ("write_rtt_s", "write RTT", "tab:blue"),
                ("read_rtt_s", "read RTT", "tab:red"))))
    xlabels = ("lateness of the cycle's start / ms", "time per cycle / ms")
    for (ax, title, series), xlabel in zip(panels, xlabels):
        # Each series as a histogram of its finite values in ms (counted a block at a time, so a
        # long run's /timing need not be in memory) with its p50 and p99.
        data = [(label, colour, x) for name, label, colour in series
                if (x := tm.get(name)) is not None and nan_extrema(x) is not None]
        if data:
            # One set of bins per panel, so the histograms overlaid on it compare bar for bar.
            lo = min(nan_extrema(x)[0] * 1e3 for _, _, x in data)
            hi = max(nan_extrema(x)[1] * 1e3 for _, _, x in data)
            bins = np.linspace(lo, hi if hi > lo else lo + 1e-3, 61)
            for label, colour, x in data:
                counts = np.zeros(len(bins) - 1)
                for (b,) in pieces(x):
                    counts += np.histogram(b[np.isfinite(b)] * 1e3, bins=bins)[0]
                p50, p99 = (percentile(x, q) * 1e3 for q in (50, 99))
                ax.hist(bins[:-1], bins=bins, weights=counts, color=colour, alpha=0.5, log=True,
                        label=f"{label}: p50 {p50:.3f} ms")
                ax.axvline(p99, color=colour, ls="--", lw=1, label=f"{label} p99 {p99:.3f} ms")
            if cycle_s:
                ax.axvline(cycle_s * 1e3, color="black", lw=1, label=f"cycle {cycle_s * 1e3:g} ms")
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no /timing messages", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("cycles (log scale)")
        ax.set_title(title, loc="left", fontsize=10)
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)
    return Path(path)
