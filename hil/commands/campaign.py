"""`hil campaign CAMPAIGN.toml --out DIR [--scheduler ADDRESS] [--workers N]`: many cases, one command.

Piles × planners × seeds × varied rig keys, each case planned, run in closed loop, recorded and
compared (what `hil run` does) in its own folder under DIR/cases, on a Dask LocalCluster (one
process worker per core, or --workers N) or on a running cluster (--scheduler tcp://host:8786).
Finished cases are kept: rerunning the same command resumes. Writes DIR/results.parquet,
DIR/summary.html and DIR/junit.xml. Exit 0 when every case passes, 1 when one fails, errs or has
no feasible plan (unless `infeasible = "skip"`), 2 for a bad campaign file, 130 on Ctrl-C (what
finished is kept; run again to resume). See docs/campaigns.md.
"""

from __future__ import annotations

import signal
from pathlib import Path

from hil.commands.run import _on_sigterm


def register(sub) -> None:
    p = sub.add_parser("campaign", help="run a campaign of cases (piles x planners x seeds x rig keys x rig fragments x faults) on Dask")
    p.add_argument("campaign", metavar="CAMPAIGN.toml", help="the campaign file (docs/campaigns.md)")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder (rerun with the same folder to resume)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (tcp://host:8786); "
                   "default: a LocalCluster on this machine")
    p.add_argument("--workers", type=int, metavar="N", help="LocalCluster process workers (default: one per core)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from hil.campaign import CampaignError, load_campaign, run_campaign

    if args.workers is not None and args.workers < 1:
        raise CampaignError(f"--workers {args.workers}: at least 1")
    campaign = load_campaign(args.campaign, args.out)
    print(f"campaign {campaign.name!r}: {len(campaign.cases)} cases -> {args.out}", flush=True)
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        result = run_campaign(campaign, Path(args.out), scheduler=args.scheduler, workers=args.workers)
    finally:
        signal.signal(signal.SIGTERM, old)
    counts: dict[str, int] = {}
    for r in result.rows:
        counts[r.get("verdict", "?")] = counts.get(r.get("verdict", "?"), 0) + 1
    print(f"{len(result.rows)} of {len(campaign.cases)} cases finished ({result.ran} run now, {result.skipped} "
          f"already done) in {result.wall_s:.1f} s: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    for r in result.rows:
        if r.get("verdict") not in ("PASS",):
            print(f"  {r.get('verdict'):10} {r.get('label')}: {(r.get('error') or r.get('failed_metrics') or '').splitlines()[0] if (r.get('error') or r.get('failed_metrics')) else ''}")
    if result.interrupted:
        print("interrupted: the finished cases are kept; run the same command again to resume")
    for k, p in result.paths.items():
        print(f"{k}: {p}")
    return result.exit_code
