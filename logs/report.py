"""Reports of runs: a self-contained HTML page (figures embedded), the figures as PNG files,
JUnit XML for CI and the metrics as JSON.

    paths = write_report(rec, compare_run(rec, rig.comparison), "out/run1")
    paths = write_compare_report([rec_a, rec_b, rec_c], "out/ptp-tvp-ls")
"""

from __future__ import annotations

import base64
import dataclasses
import datetime
import html
import json
import math
from pathlib import Path

from logs import plots
from logs.boulders import boulder_rows, plant_boulders
from logs.columns import first_last_finite
from logs.compare import OTHER_ENERGIES, SIGNALS, RunComparison, RunSummary, cycle_s, summarise_runs
from logs.interactive import write_interactive
from logs.junit import write_junit
from logs.reader import Recording

_ENERGY = ("hoist_energy_J", "crowd_energy_J", "volume_m3", "fill_factor")
# What compare_run and the figures read (`hil report`, `hil run`): a recording's other columns are
# skipped while reading.
REPORT_FIELDS = {
    "/plan": ("t_s", *SIGNALS, *_ENERGY, "rope_speed_m_s", "handle_speed_m_s"),
    "/feedback": ("t_s", "cycle", "log_time_ns", *SIGNALS, *(f"extra.{n}" for n in _ENERGY), "extra.hoist_power_W",
                  "extra.crowd_power_W", "extra.rope_speed_m_s", "extra.handle_speed_m_s",
                  *(f"extra.{n}" for _m, cumulative, _p, _note in OTHER_ENERGIES for n in cumulative)),
    "/setpoint": ("t_s", "hoist_setpoint_mA", "crowd_setpoint_mA"),
    "/timing": ("lateness_s", "write_rtt_s", "read_rtt_s", "work_s", "overrun"),
}


_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 8px;font-size:0.9em}
th{background:#f3f3f3;text-align:left}.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.scroll{overflow-x:auto;max-width:100%}td{overflow-wrap:anywhere}
.PASS{background:#dff5df}.FAIL{background:#f9d6d6;font-weight:bold}.NA{background:#f6f0d0}
.banner{padding:0.6em 1em;margin:1em 0;border-radius:4px}.cut{background:#f9d6d6}.ok{background:#dff5df}
.bad{background:#f9d6d6}img{max-width:100%}code{font-size:0.9em}
"""


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<p><img alt="{html.escape(path.stem)}" src="data:image/png;base64,{data}"></p>'


def _table(head: list[str], rows: list[list[str]], classes: list[str] | None = None,
           num_cols: tuple[int, ...] = ()) -> str:
    """A table in a horizontally scrolling box (a narrow window scrolls it instead of cutting
    it off); the columns in `num_cols` right-aligned with tabular figures."""
    def cell(tag, i, text):
        cls = ' class="num"' if i in num_cols else ""
        return f"<{tag}{cls}>{html.escape(text)}</{tag}>"

    out = ['<div class="scroll"><table><tr>' + "".join(cell("th", i, h) for i, h in enumerate(head)) + "</tr>"]
    for r, row in enumerate(rows):
        cls = f' class="{classes[r]}"' if classes and classes[r] else ""
        out.append(f"<tr{cls}>" + "".join(cell("td", i, c) for i, c in enumerate(row)) + "</tr>")
    out.append("</table></div>")
    return "\n".join(out)


METRIC_HEAD = ["metric", "value", "unit", "limit", "status", "note"]
METRIC_NUM = (1, 3)  # value and limit columns


def metric_rows(comp: RunComparison) -> list[list[str]]:
    return [[m.name, m.value_text(), m.unit, m.limit_text(), m.status, m.note]
            for m in comp.metrics]


def _page(title: str, body: list[str]) -> str:
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{_CSS}</style></head><body>\n<h1>{html.escape(title)}</h1>\n"
            + "\n".join(body) + f"\n<p><small>written {stamp} by hil report</small></p></body></html>\n")


def write_report(rec: Recording, comparison: RunComparison, out_dir: str | Path,
                 plotly_js: str = "directory") -> dict[str, Path]:
    """Write report.html, report_interactive.html, fig14_speeds.png, fig15_forces.png,
    timing_hist.png, junit.xml and metrics.json into out_dir; return their paths by kind.
    `plotly_js`: where the interactive page finds plotly (`logs.interactive.write_interactive`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {
        "fig14": plots.fig14_speeds(rec, out / "fig14_speeds.png"),
        "fig15": plots.fig15_forces(rec, out / "fig15_forces.png"),
        "timing": plots.timing_histogram(rec, out / "timing_hist.png", cycle_s(rec)),
    }
    paths["interactive"] = write_interactive(rec, out / "report_interactive.html", plotly_js=plotly_js)
    paths["junit"] = write_junit([comparison], out / "junit.xml", [run_span_s(rec)], [run_start_iso(rec)])
    boulders = plant_boulders(rec)
    doc = {"recording": str(rec.path), "status": rec.status_line(), "plant": plant_of(rec), "metadata": rec.metadata,
           "plan_meta": rec.plan_meta,
           "plant_boulders": None if boulders is None else {"known": boulders[1], "boulders": boulders[0]},
           **comparison.to_dict()}
    paths["metrics"] = out / "metrics.json"
    paths["metrics"].write_text(json.dumps(doc, indent=2, allow_nan=False))

    verdict = "PASS" if comparison.passed else "FAIL"
    body = [
        f'<div class="banner {"ok" if rec.intact else "cut"}">{html.escape(rec.status_line())}</div>',
        f'<div class="banner ok">Plant: <b>{html.escape(plant_of(rec))}</b></div>',
        f'<div class="banner {"ok" if comparison.passed else "bad"}"><b>{verdict}</b>: '
        f"{sum(m.passed is True for m in comparison.metrics)} limits met, {len(comparison.failures)} exceeded, "
        f"{sum(m.checked and m.passed is None for m in comparison.metrics)} not evaluated</div>",
        '<p><a href="report_interactive.html">Interactive plots</a> (zoom and pan on one time axis; '
        "open it from this folder, beside plotly.min.js)</p>",
        "<h2>Boulders in the plant</h2>", _boulders_html(rec, boulders),
        "<h2>Metrics</h2>",
        _table(METRIC_HEAD, metric_rows(comparison),
               [m.status.replace("N/A", "NA") if m.checked else "" for m in comparison.metrics], METRIC_NUM),
        "<h2>Motor speeds, planned and actual (Fig. 14)</h2>", _img(paths["fig14"]),
        "<h2>Forces, planned and actual (Fig. 15)</h2>", _img(paths["fig15"]),
        "<h2>Cycle timing</h2>", _img(paths["timing"]),
        "<h2>Events</h2>",
        _table(["t / s", "level", "kind", "message"],
               [[_fmt(e.get("t_s")), str(e.get("level", "")), str(e.get("kind", "")), str(e.get("message", ""))]
                for e in rec.events], num_cols=(0,)),
        "<h2>Run metadata</h2>",
        _table(["key", "value"], [[k, v] for k, v in sorted(rec.metadata.items())]),
        "<h2>Plan metadata</h2>",
        _table(["key", "value"], [[k, v] for k, v in sorted(rec.plan_meta.items())]),
        "<h2>Attachments</h2>",
        _table(["name", "bytes"], [[k, str(len(v))] for k, v in sorted(rec.attachments.items())], num_cols=(1,)),
    ]
    paths["html"] = out / "report.html"
    paths["html"].write_text(_page(f"Run report: {rec.label}", body), encoding="utf-8")
    return paths


def _boulders_html(rec: Recording, boulders) -> str:
    if boulders is None:
        return "<p>not recorded (a recording made before the plant's boulders were recorded)</p>"
    rows, known = boulder_rows(rec), boulders[1]
    if not rows:
        return f"<p>none (from {html.escape(known)})</p>"
    return (f"<p>{len(rows)} boulder(s), from {html.escape(known)}; seeded: buried ones of the rig's "
            "<code>[plant] boulder_count</code>; scan: where the scan shows a bump (height above the pile's shape)</p>"
            + _table(["source", "y / m", "z / m", "radius / m", "height / m"], rows, num_cols=(1, 2, 3, 4)))


def plant_of(rec: Recording) -> str:
    """Which plant ran, from the recording's metadata (`plant`, `plant_set`)."""
    label = rec.metadata.get("plant") or ""
    plant_set = rec.metadata.get("plant_set") or ""
    if label:
        return label
    return f"{plant_set} plant set" if plant_set else "not recorded (a recording made before plant sets existed)"


def run_span_s(rec: Recording) -> float:
    """The span of the run's recorded cycles (s): last minus first /feedback t_s."""
    t = rec.feedback.get("t_s")
    ends = first_last_finite(t) if t is not None and len(t) else None
    return ends[1] - ends[0] if ends else 0.0


def run_start_iso(rec: Recording) -> str | None:
    """The wall time of the run's first cycle, ISO 8601 in UTC (JUnit's timestamp)."""
    ns = rec.feedback.get("log_time_ns")
    if ns is None or not len(ns):
        return None
    return datetime.datetime.fromtimestamp(int(ns[0]) / 1e9, datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S")


def _fmt(v, digits: int = 4) -> str:
    if v is None:
        return ""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return "" if not math.isfinite(f) else f"{f:.{digits}g}"


SUMMARY_HEAD = ["run", "J planned", "J actual", "V / m3", "fill factor", "t_f / s", "E_per / kWh m-3"] + [
    f"RMSE {s} vs first" for s in SIGNALS
] + ["plant"]


def summary_rows(summaries: list[RunSummary]) -> list[list[str]]:
    rows = []
    for s in summaries:
        rows.append([s.label + (" (cut off or damaged)" if s.truncated else ""), _fmt(s.J), _fmt(s.J_actual), _fmt(s.V_m3),
                     _fmt(s.fill_factor),
                     _fmt(s.t_f_s), _fmt(s.energy_per_volume_kWh_m3)]
                    + [_fmt(s.rmse_vs_reference.get(n)) for n in SIGNALS] + [s.plant_set or "?"])
    return rows


def write_compare_report(recs: list[Recording], out_dir: str | Path, labels: list[str] | None = None,
                         comparisons: list[RunComparison] | None = None) -> dict[str, Path]:
    """Fig. 16 overlay, the Table 5 style summary (compare.html, compare.json) and, given the
    per-run comparisons, their JUnit XML."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    labels = _unique(labels or run_labels(recs))
    if comparisons:
        comparisons = [dataclasses.replace(c, label=lab) for c, lab in zip(comparisons, labels)]
    summaries = [dataclasses.replace(s, label=lab) for s, lab in zip(summarise_runs(recs), labels)]
    paths = {"fig16": plots.fig16_overlay(recs, out / "fig16_overlay.png", labels)}
    doc = {"runs": [{"recording": str(r.path), **_clean(s.__dict__)} for r, s in zip(recs, summaries)]}
    if comparisons:
        doc["comparisons"] = [c.to_dict() for c in comparisons]
        paths["junit"] = write_junit(comparisons, out / "junit.xml", [run_span_s(r) for r in recs],
                                     [run_start_iso(r) for r in recs])
    paths["json"] = out / "compare.json"
    paths["json"].write_text(json.dumps(doc, indent=2, allow_nan=False))
    body = [
        "<h2>Runs (Table 5 columns; RMSE of each run's actual against the first run's actual)</h2>",
        _table(SUMMARY_HEAD, summary_rows(summaries), num_cols=tuple(range(1, len(SUMMARY_HEAD)))),
        "<h2>Actual motor speeds and forces overlaid (Fig. 16)</h2>", _img(paths["fig16"]),
        "<h2>Recordings</h2>",
        _table(["run", "status"], [[lab, r.status_line()] for lab, r in zip(labels, recs)]),
    ]
    if comparisons:
        for lab, c in zip(labels, comparisons):
            body += [f"<h3>{html.escape(lab)}: planned against actual ({'PASS' if c.passed else 'FAIL'})</h3>",
                     _table(METRIC_HEAD, metric_rows(c), [m.status.replace("N/A", "NA") if m.checked else ""
                                                          for m in c.metrics], METRIC_NUM)]
    paths["html"] = out / "compare.html"
    paths["html"].write_text(_page("Run comparison: " + ", ".join(labels), body), encoding="utf-8")
    return paths


def run_labels(recs: list[Recording]) -> list[str]:
    """A label per run that tells the runs apart: each run's own `label` metadata where it has
    one; otherwise the planner when the planners differ (PTP against TVP and LS), else the
    run's folder (out/bench-2/run.mcap -> bench-2), else its file name."""
    def own(rec):
        return rec.metadata.get("label")

    picks = (lambda r: r.metadata.get("planner") or r.path.stem, lambda r: r.path.parent.name or r.path.stem,
             lambda r: r.path.stem)
    for pick in picks:
        labels = [own(r) or pick(r) for r in recs]
        if len(set(labels)) == len(labels):
            return labels
    return _unique([own(r) or picks[0](r) for r in recs])  # the same file twice


def _unique(labels: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for lab in labels:
        seen[lab] = seen.get(lab, 0) + 1
        out.append(lab if seen[lab] == 1 else f"{lab} #{seen[lab]}")
    return out


def _clean(d: dict) -> dict:
    def fix(v):
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v
    return {k: fix(v) for k, v in d.items()}
