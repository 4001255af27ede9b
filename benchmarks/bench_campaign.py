"""Campaigns on Dask: closed-loop cases per minute with a LocalCluster of 1 and 2 workers (same
cases, same run), the overhead per case outside the case's own work, a resume of 1000 finished
cases, and from these figures what a 10 000-case campaign takes on a 16-worker cluster."""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from hil.campaign import load_campaign, run_campaign


def _campaign_file(d: Path, n_cases: int) -> Path:
    p = d / "campaign.toml"
    values = ", ".join(repr(30000.0 + 1000.0 * i) for i in range(n_cases))
    p.write_text(f"""
[campaign]
name = "bench"
methods = ["ptp"]
seeds = [1]
settle_s = 0.5

[[vary]]
key = "material.K1_Pa"
values = [{values}]
""")
    return p


def _throughput(n_cases: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        camp = load_campaign(_campaign_file(d, n_cases))
        t0 = time.perf_counter()
        res = run_campaign(camp, d / "out", workers=workers, progress=False)
        wall = time.perf_counter() - t0
        rows = res.rows
        case_s = [float(r["case_wall_s"]) for r in rows if r.get("case_wall_s") is not None]
        task_s = [float(r["wall_s"]) for r in rows if r.get("wall_s") is not None]
        size = sum(f.stat().st_size for f in (d / "out" / "cases").rglob("*") if f.is_file()) / len(rows)
        return {"workers": workers, "cases": len(rows), "wall_s": wall, "passed": sum(r["verdict"] == "PASS" for r in rows),
                "case_median_s": statistics.median(case_s), "task_median_s": statistics.median(task_s),
                "sum_case_s": sum(case_s), "per_case_overhead": statistics.median(
                    [(t - c) / c for t, c in zip(task_s, case_s)]), "bytes_per_case": size}


def _resume(n_cases: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        path = _campaign_file(d, n_cases)
        camp = load_campaign(path)
        template = {"verdict": "PASS", "plan_feasible": True, "J": 0.6, "fill_planned": 1.05, "fill_actual": 1.06,
                    "t_f_s": 13.8, "E_per_planned_kWh_m3": 0.03, "hoist_speed_rmse_pct": 1.3,
                    "crowd_speed_rmse_pct": 1.5, "wall_s": 2.0, "case_wall_s": 1.9, "error": ""}
        for i, c in enumerate(camp.cases):
            cd = d / "out" / "cases" / c.key
            cd.mkdir(parents=True)
            row = {"campaign": camp.name, "case": c.key, "label": c.label, "cloud": c.cloud_label, "method": c.method,
                   "seed": c.seed, "param.material.K1_Pa": c.params["material.K1_Pa"], "case_dir": str(cd),
                   **template, "J": 0.5 + i * 1e-4}
            (cd / "result.json").write_text(json.dumps(row))
        t0 = time.perf_counter()
        camp2 = load_campaign(path)
        t_load = time.perf_counter() - t0
        res = run_campaign(camp2, d / "out", progress=False)
        total = time.perf_counter() - t0
        assert res.ran == 0 and res.skipped == n_cases
        return {"cases": n_cases, "load_s": t_load, "total_s": total}


def run(quick: bool = False) -> str:
    n = 4 if quick else 8
    one = _throughput(n, 1)
    two = _throughput(n, 2)
    resume = _resume(1000)
    speedup = one["wall_s"] / two["wall_s"]
    lines = [
        "## Campaigns (Dask LocalCluster)",
        "",
        f"{n} closed-loop PTP cases on the sample pile (K1 varied: every case plans, runs 14.8 s of plant time "
        "through `fmu:` as fast as possible, records and reports), the same cases with 1 and with 2 process "
        f"workers in one run of `python -m benchmarks campaign`, on this {os.cpu_count()}-core machine "
        "(shared: other work runs beside it, so read the ratio with care).",
        "",
        "| workers | cases | wall (s) | cases/min | case median (s) | task median (s) | overhead per case | "
        "Σ case / (wall × workers) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in (one, two):
        util = r["sum_case_s"] / (r["wall_s"] * r["workers"])
        lines.append(f"| {r['workers']} | {r['cases']} ({r['passed']} PASS) | {r['wall_s']:.1f} | "
                     f"{60 * r['cases'] / r['wall_s']:.1f} | {r['case_median_s']:.2f} | {r['task_median_s']:.2f} | "
                     f"{100 * r['per_case_overhead']:.1f} % | {100 * util:.0f} % |")
    lines += [
        "",
        f"Scaling from 1 to 2 workers: **{speedup:.2f}×** (target ≥ 1.8× on an idle machine). The wall time "
        "includes starting the cluster (about 1–2 s) and the first case of each worker, which also starts "
        "its case process and imports the libraries; the overhead per case is the task as the worker saw it "
        "against the case inside its process (hand-over through the pipe, the row back). "
        f"A case folder holds {two['bytes_per_case'] / 2**20:.2f} MiB (recording, plan, report, figures; "
        "plotly.min.js once per campaign).",
        "",
        f"Resume of {resume['cases']} finished cases with nothing left to do: **{resume['total_s']:.2f} s** "
        f"(reading and expanding the campaign file {resume['load_s']:.2f} s, then checking 1000 result files "
        "and writing results.parquet, junit.xml and summary.html; no cluster is started). Target ≤ 2 s.",
        "",
        "### On paper: 10 000 cases on a 16-worker cluster",
        "",
    ]
    case_s = two["case_median_s"]
    total_h = 10000 * case_s / 16 / 3600
    mib = two["bytes_per_case"] * 10000 / 2**30
    lines += [
        f"- Work: 10 000 × {case_s:.1f} s (the median case here) / 16 workers ≈ **{total_h:.1f} h**, if each "
        "worker has a core of its own (the plant and the planner are single-threaded per case).",
        "- Scheduler: Dask's per-task overhead is about a millisecond; 10 000 tasks cost seconds over "
        "hours: not the bottleneck. One task per case keeps a crash to one case.",
        "- Result gathering: one row of about 2 kB a case comes back through the scheduler as the case "
        "finishes (20 MB in all); the caller writes each result.json at once, so memory stays small and "
        "an interruption loses nothing finished.",
        f"- Storage: about {two['bytes_per_case'] / 2**20:.1f} MiB a case ≈ **{mib:.0f} GiB** for 10 000 cases "
        f"on the shared folder the workers write to; at 16 cases every {case_s:.1f} s that is about "
        f"{16 * two['bytes_per_case'] / case_s / 2**20:.0f} MB/s, within a NAS's reach; "
        "the recordings dominate; the reports can be regenerated from them (`hil report`).",
        "- The end: results.parquet, junit.xml and summary.html from 10 000 rows take a few seconds "
        "(the resume above: 1000 rows in the measured time).",
        "- The first bottleneck to expect is storage throughput on a slow shared folder, then the "
        "caller's result loop if cases become much shorter than a second.",
    ]
    return "\n".join(lines) + "\n"
