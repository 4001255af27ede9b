"""What a campaign leaves for people and for CI: results.parquet (one row per case), summary.html
(shares per axis value, Table 5 over all piles as distributions, sensitivity to each varied
parameter, the worst cases linked to their reports) and junit.xml (one test case per case)."""

from __future__ import annotations

import datetime
import html
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

# The fixed columns of results.parquet: name -> arrow type name.
COLUMNS = {
    "campaign": "string", "case": "string", "label": "string", "cloud": "string", "cloud_path": "string",
    "cloud_sha256": "string", "method": "string", "seed": "int64", "rig": "string", "fault": "string",
    "verdict": "string", "plan_feasible": "bool", "J": "float64", "fill_planned": "float64",
    "fill_actual": "float64", "t_f_s": "float64", "E_per_planned_kWh_m3": "float64",
    "hoist_speed_rmse_pct": "float64", "crowd_speed_rmse_pct": "float64", "hoist_force_rmse_pct": "float64",
    "crowd_force_rmse_pct": "float64", "energy_planned_J": "float64", "energy_actual_J": "float64",
    "energy_error_pct": "float64", "failed_metrics": "string", "run_outcome": "string", "error": "string",
    "fault_expect": "string", "fault_reaction_s": "float64", "fault_message": "string",
    "wall_s": "float64", "case_wall_s": "float64", "worker": "string", "isolated": "bool", "case_dir": "string",
    "report": "string",
}


def _num(v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


def write_parquet(rows: list[dict], path: Path, param_keys: list[str]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    fields, arrays = [], []
    for name, typ in COLUMNS.items():
        values = [r.get(name) for r in rows]
        if typ == "float64":
            values = [None if v is None or not math.isfinite(_num(v)) else _num(v) for v in values]
        elif typ == "int64":
            values = [None if v is None else int(v) for v in values]
        elif typ == "bool":
            values = [None if v is None else bool(v) for v in values]
        else:
            values = [None if v is None else str(v) for v in values]
        fields.append(pa.field(name, {"string": pa.string(), "int64": pa.int64(), "bool": pa.bool_(),
                                      "float64": pa.float64()}[typ]))
        arrays.append(pa.array(values, fields[-1].type))
    for key in param_keys:
        col = f"param.{key}"
        values = [r.get(col) for r in rows]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values if v is not None)
        typ = pa.float64() if numeric else pa.string()
        values = [None if v is None else (float(v) if numeric else str(v)) for v in values]
        fields.append(pa.field(col, typ))
        arrays.append(pa.array(values, typ))
    pq.write_table(pa.Table.from_arrays(arrays, schema=pa.schema(fields)), path)
    return path


def write_junit(campaign, rows: list[dict], path: Path) -> Path:
    """One test case per campaign case (junit-10 layout, as the run reports)."""
    root = ET.Element("testsuites", name=f"hil.campaign {campaign.name}")
    suite = ET.SubElement(root, "testsuite", name=campaign.name, tests=str(len(rows)), failures="0", errors="0")
    fails = errors = skipped = 0
    total = 0.0
    for r in rows:
        t = _num(r.get("wall_s"))
        t = t if math.isfinite(t) else 0.0
        total += t
        case = ET.SubElement(suite, "testcase", classname=campaign.name, name=r.get("label", r.get("case", "?")),
                             time=f"{t:.3f}")
        verdict = r.get("verdict")
        text = _case_line(r)
        if verdict == "FAIL":
            fails += 1
            ET.SubElement(case, "failure", type="LimitExceeded", message=text).text = text
        elif verdict == "INFEASIBLE":
            if campaign.infeasible == "skip":
                skipped += 1
                ET.SubElement(case, "skipped", message=text)
            else:
                fails += 1
                ET.SubElement(case, "failure", type="NoFeasibleDig", message=text).text = text
        elif verdict != "PASS":
            errors += 1
            ET.SubElement(case, "error", type="CaseError", message=text).text = str(r.get("error", ""))
        ET.SubElement(case, "system-out").text = f"{text}\nfolder: {r.get('case_dir', '')}"
    suite.set("failures", str(fails))
    suite.set("errors", str(errors))
    suite.set("skipped", str(skipped))
    suite.set("time", f"{total:.3f}")
    suite.set("timestamp", datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S"))
    for k, v in (("tests", len(rows)), ("failures", fails), ("errors", errors), ("time", f"{total:.3f}")):
        root.set(k, str(v))
    tree = ET.ElementTree(root)
    ET.indent(tree)
    tree.write(path, encoding="utf-8", xml_declaration=True)
    return path


def _case_line(r: dict) -> str:
    parts = [f"{r.get('verdict')}"]
    if r.get("J") is not None:
        parts.append(f"J {_num(r['J']):.4f}")
    if r.get("fill_planned") is not None and r.get("fill_actual") is not None:
        parts.append(f"fill {_num(r['fill_planned']):.3f} planned, {_num(r['fill_actual']):.3f} actual")
    for k in ("hoist_speed_rmse_pct", "crowd_speed_rmse_pct"):
        if r.get(k) is not None:
            parts.append(f"{k.split('_')[0]} speed RMSE {_num(r[k]):.2f} %")
    if r.get("fault") not in (None, "", "none"):
        parts.append(f"fault {r['fault']} (expect {r.get('fault_expect')}): {r.get('fault_message') or ''}".rstrip(": "))
    if r.get("failed_metrics"):
        parts.append(f"failed: {r['failed_metrics']}")
    if r.get("error"):
        parts.append(str(r["error"]).splitlines()[0])
    return "; ".join(parts)


# -- summary.html -------------------------------------------------------------------------------
_CSS = """body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1150px;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 8px;font-size:0.9em}
th{background:#f3f3f3;text-align:left}.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.scroll{overflow-x:auto}.PASS{background:#dff5df}.FAIL,.ERROR{background:#f9d6d6}.INFEASIBLE{background:#f6f0d0}
img{max-width:100%}"""


def _table(head: list[str], rows: list[list[str]], num_from: int = 1, classes: list[str] | None = None) -> str:
    out = ['<div class="scroll"><table><tr>' + "".join(
        f'<th{" class=num" if i >= num_from else ""}>{html.escape(h)}</th>' for i, h in enumerate(head)) + "</tr>"]
    for j, row in enumerate(rows):
        cls = f' class="{classes[j]}"' if classes and classes[j] else ""
        out.append(f"<tr{cls}>" + "".join(
            f'<td{" class=num" if i >= num_from else ""}>{c}</td>' for i, c in enumerate(row)) + "</tr>")
    return "\n".join(out) + "</table></div>"


def _q(values: list[float]) -> str:
    v = np.array([x for x in values if x is not None and math.isfinite(x)])
    if not len(v):
        return "–"
    if len(v) == 1:
        return f"{v[0]:.4g}"
    p10, p50, p90 = np.percentile(v, [10, 50, 90])
    return f"{p50:.4g} [{p10:.4g}–{p90:.4g}]"


def _pct(n: int, d: int) -> str:
    return f"{100.0 * n / d:.0f} % ({n}/{d})" if d else "–"


def _axis_rows(rows: list[dict], col: str) -> list[list[str]]:
    values: dict[Any, list[dict]] = {}
    for r in rows:
        values.setdefault(r.get(col), []).append(r)
    out = []
    for v, rs in sorted(values.items(), key=lambda kv: (str(type(kv[0])), kv[0] if kv[0] is not None else "")):
        feasible = sum(1 for r in rs if r.get("plan_feasible"))
        passed = sum(1 for r in rs if r.get("verdict") == "PASS")
        errors = sum(1 for r in rs if r.get("verdict") == "ERROR")
        out.append([html.escape(str(v)), str(len(rs)), _pct(feasible, len(rs)), _pct(passed, len(rs)), str(errors),
                    _q([_num(r.get("J")) for r in rs]), _q([_num(r.get("fill_actual")) for r in rs])])
    return out


def _plots(rows: list[dict], param_keys: list[str], out: Path) -> dict[str, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = {}
    methods = [m for m in ("ptp", "tvp", "ls") if any(r.get("method") == m for r in rows)]
    if methods:
        fig, axes = plt.subplots(1, 4, figsize=(13, 3.4))
        for ax, (col, title) in zip(axes, (("J", "J (planned)"), ("fill_actual", "fill factor (actual)"),
                                           ("t_f_s", "t_f / s"), ("E_per_planned_kWh_m3", "E_per / kWh m⁻³"))):
            data = [[_num(r.get(col)) for r in rows if r.get("method") == m and math.isfinite(_num(r.get(col)))]
                    for m in methods]
            if any(data):
                ax.boxplot([d if d else [math.nan] for d in data], tick_labels=[m.upper() for m in methods])
            ax.set_title(title, fontsize=10)
        fig.suptitle("Table 5 over every pile of the campaign", fontsize=11)
        fig.tight_layout()
        paths["table5"] = out / "table5_distributions.png"
        fig.savefig(paths["table5"], dpi=100)
        plt.close(fig)
    for key in param_keys:
        col = f"param.{key}"
        groups: dict[tuple, list[dict]] = {}
        for r in rows:
            if isinstance(r.get(col), (int, float)) and not isinstance(r.get(col), bool):
                groups.setdefault((r.get("method"), r[col]), []).append(r)
        xs = sorted({x for _, x in groups})
        if len(xs) < 2:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
        for ax, (ycol, title) in zip(axes, (("J", "J (planned)"), ("fill_actual", "fill factor (actual)"))):
            for m in methods:
                ys = []
                for x in xs:
                    vals = [_num(r.get(ycol)) for r in groups.get((m, x), [])]
                    vals = [v for v in vals if math.isfinite(v)]
                    ys.append(float(np.median(vals)) if vals else math.nan)
                ax.plot(xs, ys, "o-" if len(xs) <= 30 else "-", label=m.upper())
            ax.set_xlabel(key)
            ax.set_title(f"median {title}", fontsize=10)
            ax.legend(fontsize=8)
        fig.tight_layout()
        paths[f"sens:{key}"] = out / f"sensitivity_{key.replace('.', '_')}.png"
        fig.savefig(paths[f"sens:{key}"], dpi=100)
        plt.close(fig)
    return paths


def _worst(rows: list[dict], n: int = 10) -> list[dict]:
    def badness(r):
        order = {"ERROR": 0, "FAIL": 1, "INFEASIBLE": 2, "PASS": 3}.get(r.get("verdict"), 0)
        rm = max((_num(r.get(k)) for k in ("hoist_speed_rmse_pct", "crowd_speed_rmse_pct")
                  if math.isfinite(_num(r.get(k)))), default=-1.0)
        return (order, -rm)

    return sorted(rows, key=badness)[:n]


def write_summary(campaign, rows: list[dict], out: Path) -> Path:
    plots = _plots(rows, campaign.vary_keys, out)
    n = len(rows)
    counts = {v: sum(1 for r in rows if r.get("verdict") == v) for v in ("PASS", "FAIL", "INFEASIBLE", "ERROR")}
    walls = [_num(r.get("wall_s")) for r in rows if math.isfinite(_num(r.get("wall_s")))]
    body = [f"<h1>Campaign: {html.escape(campaign.name)}</h1>",
            f"<p>{n} cases from <code>{html.escape(campaign.source)}</code>: "
            + ", ".join(f"{k} {v}" for k, v in counts.items())
            + (f"; case wall time median {np.median(walls):.2f} s, total {sum(walls):.0f} s" if walls else "")
            + "</p>"]
    head = ["value", "cases", "feasible plan", "PASS", "errors", "J median [p10–p90]", "actual fill median [p10–p90]"]
    for col, title in (("method", "planner"), ("cloud", "pile"), ("seed", "seed"), ("rig", "rig fragment"),
                       ("fault", "fault"), *((f"param.{k}", k) for k in campaign.vary_keys)):
        if col in ("rig", "fault") and len({r.get(col) for r in rows}) < 2:
            continue  # the axis was not used
        if len({r.get(col) for r in rows}) >= 1:
            body += [f"<h2>By {html.escape(title)}</h2>", _table(head, _axis_rows(rows, col))]
    if "table5" in plots:
        body += ["<h2>Table 5 over all piles (distributions)</h2>",
                 f'<p><img src="{plots["table5"].name}" alt="Table 5 distributions"></p>']
        t5 = []
        for m in ("ptp", "tvp", "ls"):
            rs = [r for r in rows if r.get("method") == m]
            if rs:
                t5.append([m.upper(), str(len(rs)), _q([_num(r.get("J")) for r in rs]),
                           _q([_num(r.get("fill_planned")) for r in rs]), _q([_num(r.get("fill_actual")) for r in rs]),
                           _q([_num(r.get("t_f_s")) for r in rs]), _q([_num(r.get("E_per_planned_kWh_m3")) for r in rs])])
        body.append(_table(["planner", "cases", "J", "fill planned", "fill actual", "t_f / s", "E_per / kWh m⁻³"], t5))
    for key in campaign.vary_keys:
        if f"sens:{key}" in plots:
            body += [f"<h2>Sensitivity to {html.escape(key)}</h2>",
                     f'<p><img src="{plots[f"sens:{key}"].name}" alt="sensitivity to {html.escape(key)}"></p>']
    worst = _worst(rows)
    body.append("<h2>Worst cases</h2>")
    wrows = []
    for r in worst:
        report = r.get("report") or ""
        link = (f'<a href="{html.escape(os.path.relpath(report, out))}">report</a>' if report
                else html.escape(os.path.relpath(r.get("case_dir", out), out)))
        wrows.append([html.escape(str(r.get("label"))), html.escape(str(r.get("verdict"))),
                      html.escape(_case_line(r)), link])
    body.append(_table(["case", "verdict", "what", "report"], wrows, num_from=99,
                       classes=[str(r.get("verdict")) for r in worst]))
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    page = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>Campaign {html.escape(campaign.name)}'
            f"</title><style>{_CSS}</style></head><body>\n" + "\n".join(body)
            + f"\n<p><small>written {stamp} by hil campaign</small></p></body></html>\n")
    path = out / "summary.html"
    path.write_text(page, encoding="utf-8")
    return path


def write_campaign_outputs(campaign, rows: list[dict], out: Path) -> dict[str, Path]:
    return {"parquet": write_parquet(rows, out / "results.parquet", campaign.vary_keys),
            "junit": write_junit(campaign, rows, out / "junit.xml"),
            "summary": write_summary(campaign, rows, out)}
