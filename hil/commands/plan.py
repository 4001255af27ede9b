"""`hil plan [CLOUD ...] [--rig FILE] [--method ptp|tvp|ls|all] --out DIR`: plan a dig and export it.

Several clouds are merged, each placed in the machine frame by its CLOUD.pose.toml sidecar or the
rig's [lidar]; dust and rain returns are removed and occlusion holes checked (rig [scan],
docs/scans.md): a hole where the dig starts is an error, one along the dig a warning, and
plan.json's "scan" says what was removed and where the holes are.

Writes DIR/plan.json (planner.plan_json), DIR/setpoints.csv (the PTP plan with --method all), the
Fig. 11 and Fig. 12 figures and, with --method all, the Table 5 comparison (printed and saved as
table5.md). The toe is found in the cloud's points, the box derived from the machine and the pile
(rig [bounds] preset), several starts searched (rig optimizer.starts); the summary gives the spread
of J and fill over the starts.

An infeasible dig is explained in the machine's terms (toe beyond reach, face too low for C4,
speed limits against the distance, ...): the least-violating plan is written to plan.json marked
``feasible: false`` with its reasons and figures for inspection, no setpoint table is written, and
the command exits 2 naming the reason. With --method all only the exported PTP plan must be
feasible; the baselines are compared whether feasible or not (plan.json says which).
"""

from __future__ import annotations

import logging
from pathlib import Path

from planner.errors import UserError

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("plan", help="plan a dig from a point cloud and export the setpoint table")
    p.add_argument("cloud", nargs="*", metavar="CLOUD",
                   help="point cloud(s) (.ply .pcd .xyz .csv .npy .las/.laz), merged; each placed by its "
                        "CLOUD.pose.toml if present, else the rig's [lidar]; default: the bundled sample pile")
    p.add_argument("--rig", metavar="FILE", help="rig file (default: the embedded rig)")
    p.add_argument("--method", choices=("ptp", "tvp", "ls", "all"), default="ptp",
                   help="planner (default ptp); all: the three, PTP exported, Table 5 printed")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory")
    p.add_argument("--k", type=int, default=None, help="PRS order (default: rig surface.default_k)")
    p.add_argument("--start", metavar="Y,Z", default=None,
                   help="fixed start pose of the teeth in m (as the encoders report it); must be at the toe")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run)


def _parse_start(text: str | None):
    if text is None:
        return None
    try:
        y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--start {text!r}: expected Y,Z in metres, e.g. --start 1.9,0.0") from None
    return (y, z)


def run(args) -> int:
    from hil.rig import load_rig
    from planner.plan import PlanError, infeasible_message, plan_dig, prepare_pile
    from planner.plan_json import write_plan_json
    from planner.scans import check_dig, prepare_files

    rig = load_rig(args.rig)
    start = _parse_start(args.start)
    cloud = prepare_files(args.cloud, rig)  # placed, merged, cleaned; errors name the file
    print(cloud.summary())
    for w in cloud.warnings:
        print(f"warning: {w}")
    pile = prepare_pile(cloud.points, rig, args.k, source=cloud.source)
    methods = ("ptp", "tvp", "ls") if args.method == "all" else (args.method,)
    exported = plan_dig(pile, rig, methods[0], start_yz_m=start, check=False)
    # a start in a hole of the scan is refused before anything is written (planner.scans)
    ty = exported.series["teeth_y_m"]
    dig_warnings = check_dig(cloud, exported.start.y_m, (float(ty.min()), float(ty.max())), rig)
    # an infeasible export is written for inspection; the baselines are not planned for it
    plans = [exported] + ([plan_dig(pile, rig, m, start_yz_m=start, check=False) for m in methods[1:]]
                          if exported.feasible else [])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from hil.session import scan_document

    scan = scan_document(cloud, dig_warnings, rig)  # with the boulders the scan shows, for a simulated plant
    write_plan_json(out / "plan.json", plans, exported.method, scan=scan)
    written = ["plan.json"]
    if exported.feasible:
        exported.profile.write_csv(out / "setpoints.csv")
        written.append("setpoints.csv")
    if not args.no_figures:
        from planner.plan_figures import fig11_convergence, fig12_states

        fig11_convergence(plans, out / "fig11_convergence.png")
        written.append("fig11_convergence.png")
        for p in plans:
            fig12_states(p, out / f"fig12_{p.method}.png")
            written.append(f"fig12_{p.method}.png")
    if len(plans) > 1:
        from planner.plan_figures import table5

        table = table5(plans)
        (out / "table5.md").write_text(table)
        written.append("table5.md")
        print(table, end="")
    for p in plans:
        print(p.summary_line())
    for w in dig_warnings:
        print(f"warning: {w}")
    for b in scan["boulders"]:
        print(f"boulder in the scan at y = {b['y_m']:.2f} m, z = {b['z_m']:.2f} m (radius {b['radius_m']:.2f} m, "
              f"{b['height_m']:.2f} m above the pile's shape): a simulated machine plant digs into it")
    print(f"wrote {', '.join(str(out / w) for w in written)}")
    if not exported.feasible:
        raise PlanError(f"{infeasible_message(exported)}; no setpoints exported, the least-violating "
                        f"plan is in {out / 'plan.json'} (feasible: false)")
    return 0
