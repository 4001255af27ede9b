"""The interactive report: planned against actual as zoomable plots (plotly), beside the static
report.html and its PNGs (which stay for CI and PDFs).

`report_interactive.html` holds the data and the layout; `plotly.min.js` beside it is the
plotting library (written once per folder, so the pages work offline and a folder of many runs
does not carry it in every page). Open the page from its folder; copy both files together.

One figure, five rows on one shared time axis (zoom one, all follow): hoist and crowd motor
speed (Fig. 14), hoist and crowd force (Fig. 15), planned dashed and actual solid, and the
setpoints sent in mA; events as vertical lines with their message on hover; a range slider under
the last row. Long runs are reduced to at most `max_points` per trace by keeping each bucket's
minimum and maximum, so peaks survive the reduction.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from logs.columns import finite_count, is_spilled, pieces
from logs.reader import Recording

ROWS = (
    ("hoist_speed_rpm", "hoist motor speed / rpm", "/plan", "/feedback"),
    ("crowd_speed_rpm", "crowd motor speed / rpm", "/plan", "/feedback"),
    ("hoist_force_N", "hoist force / N", "/plan", "/feedback"),
    ("crowd_force_N", "crowd force / N", "/plan", "/feedback"),
)
_LEVEL_COLOUR = {"info": "#888888", "warning": "#e69f00", "error": "#d62728"}


def envelope(t, y, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to at most `max_points` by each bucket's min and max, in time order.
    Spilled columns are read a block at a time, to the same points."""
    if is_spilled(t, y):
        return _envelope_blocks(t, y, max_points)
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    n = len(t)
    if n <= max_points:
        return t, y
    buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, buckets + 1).astype(int)
    idx = []
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        seg = y[a:b]
        i, j = a + int(np.argmin(seg)), a + int(np.argmax(seg))
        idx.extend(sorted({i, j}))
    idx = np.asarray(idx)
    return t[idx], y[idx]


def _envelope_blocks(t, y, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """`envelope` over blocks: a bucket that spans two blocks keeps its first minimum and first
    maximum across both, as argmin and argmax over the whole bucket would."""
    n = finite_count(t, y)
    finite = ((tb[np.isfinite(tb) & np.isfinite(yb)], yb[np.isfinite(tb) & np.isfinite(yb)]) for tb, yb in pieces(t, y))
    if n <= max_points:
        parts = list(finite)
        return np.concatenate([p[0] for p in parts] or [np.empty(0)]), np.concatenate([p[1] for p in parts] or [np.empty(0)])
    edges = np.linspace(0, n, max(1, max_points // 2) + 1).astype(int)
    out: list[tuple[int, float, float]] = []  # (index among the finite samples, t, y)
    cur: list | None = None  # [bucket, (lo index, t, y), (hi index, t, y)]
    g = 0
    for tb, yb in finite:
        i = 0
        while i < len(tb):
            b = int(np.searchsorted(edges, g + i, side="right")) - 1
            end = min(int(edges[b + 1]) - g, len(tb))
            seg = yb[i:end]
            j, k = i + int(np.argmin(seg)), i + int(np.argmax(seg))
            lo, hi = (g + j, tb[j], yb[j]), (g + k, tb[k], yb[k])
            if cur is None or cur[0] != b:
                if cur is not None:
                    out += sorted({cur[1], cur[2]})
                cur = [b, lo, hi]
            else:
                cur[1] = lo if lo[2] < cur[1][2] else cur[1]
                cur[2] = hi if hi[2] > cur[2][2] else cur[2]
            i = end
        g += len(tb)
    if cur is not None:
        out += sorted({cur[1], cur[2]})
    return np.array([p[1] for p in out]), np.array([p[2] for p in out])


def write_interactive(rec: Recording, path: str | Path, max_points: int = 20000,
                      plotly_js: str = "directory") -> Path:
    """Write the interactive page for `rec` to `path`. `plotly_js`: "directory" writes
    plotly.min.js beside the page; a path ending in .js (relative to the page) links a copy that
    is already there, as a campaign does for all its cases (`write_plotly_js`)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    path = Path(path)
    titles = [r[1] for r in ROWS] + ["setpoints sent / mA"]
    fig = make_subplots(rows=len(titles), cols=1, shared_xaxes=True, vertical_spacing=0.03,
                        subplot_titles=titles)
    plan, fb, sp = rec.plan, rec.feedback, rec.topics.get("/setpoint", {})
    for row, (name, title, _, _) in enumerate(ROWS, start=1):
        unit = title.rsplit("/ ", 1)[-1]
        for src, label, dash, colour in ((plan, "planned", "dash", "#1f77b4"), (fb, "actual", "solid", "#d62728")):
            if name in src and "t_s" in src:
                t, y = envelope(src["t_s"], src[name], max_points)
                fig.add_trace(go.Scattergl(x=t, y=y, name=f"{label} {title}", legendgroup=label,
                                           line={"dash": dash, "color": colour, "width": 1.5},
                                           hovertemplate=f"t %{{x:.3f}} s<br>{label} %{{y:.4g}} {unit}"),
                              row=row, col=1)
        fig.update_yaxes(title_text=unit, row=row, col=1)
    for name, colour in (("hoist_setpoint_mA", "#2ca02c"), ("crowd_setpoint_mA", "#9467bd")):
        if name in sp and "t_s" in sp:
            t, y = envelope(sp["t_s"], sp[name], max_points)
            fig.add_trace(go.Scattergl(x=t, y=y, name=name.replace("_", " "), line={"color": colour, "width": 1.2},
                                       hovertemplate="t %{x:.3f} s<br>%{y:.4g} mA"), row=len(titles), col=1)
    fig.update_yaxes(title_text="mA", row=len(titles), col=1)
    for ev in rec.events:
        t = ev.get("t_s")
        if t is None or not np.isfinite(t):
            continue
        level = str(ev.get("level", "info"))
        fig.add_vline(x=float(t), line={"color": _LEVEL_COLOUR.get(level, "#888888"), "width": 1, "dash": "dot"})
        fig.add_trace(go.Scatter(x=[float(t)], y=[0], mode="markers", marker={"color": _LEVEL_COLOUR.get(level),
                                                                              "size": 7, "symbol": "triangle-up"},
                                 name=f"event {ev.get('kind')}", showlegend=False,
                                 hovertext=html.escape(f"{ev.get('kind')} ({level}): {ev.get('message')}"),
                                 hoverinfo="text+x"), row=len(titles), col=1)
    fig.update_xaxes(title_text="time since the first cycle / s", row=len(titles), col=1,
                     rangeslider={"visible": True, "thickness": 0.05})
    title = f"Planned against actual: {rec.label}" + (" (CUT OFF)" if rec.truncated else "")
    fig.update_layout(height=1300, title={"text": title, "y": 0.995, "yanchor": "top"},
                      hovermode="x unified", legend={"orientation": "h", "y": 1.015, "yanchor": "bottom"},
                      margin={"l": 70, "r": 20, "t": 150, "b": 40}, template="plotly_white")
    fig.write_html(path, include_plotlyjs=plotly_js, full_html=True, config={"responsive": True})
    return path


def write_plotly_js(path: str | Path) -> Path:
    """plotly.min.js (the library the interactive pages load) written to `path`, once."""
    path = Path(path)
    if not path.exists():
        from plotly.offline import get_plotlyjs

        tmp = path.with_name(f".{path.name}.partial")
        tmp.write_text(get_plotlyjs(), encoding="utf-8")
        tmp.replace(path)
    return path
