"""`hil plan [CLOUD ...] [--rig FILE] [--method ptp|tvp|ls|all] --out DIR`: plan a dig and export it.

Several clouds are merged, each placed in the machine frame by its CLOUD.pose.toml sidecar or the
rig's [lidar]; dust and rain returns are removed and occlusion holes checked (rig [scan],
docs/scans.md): a hole where the dig starts is an error, one along the dig a warning, and
plan.json's "scan" says what was removed and where the holes are.

Writes DIR/plan.json, DIR/setpoints.csv (the PTP plan with --method all), the Fig. 11 and Fig. 12
figures and, with --method all, the Table 5 comparison (printed and saved as table5.md). An
infeasible dig prints the violated constraints and exits 2 (the CLI's UserError status);
nothing is written then. With --method all only the exported PTP plan must be feasible; the
baselines are compared whether feasible or not (plan.json says which).
"""

from __future__ import annotations

import dataclasses
import json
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
    from planner.constraints import describe_violations
    from planner.plan import PlanError, fit_points, plan_dig
    from planner.scans import check_dig, prepare_files

    rig = load_rig(args.rig)
    start = _parse_start(args.start)
    cloud = prepare_files(args.cloud, rig)  # errors name the file
    print(cloud.summary())
    for w in cloud.warnings:
        print(f"warning: {w}")
    fit = fit_points(cloud.points, rig, args.k, source=cloud.source)
    methods = ("ptp", "tvp", "ls") if args.method == "all" else (args.method,)
    exported = plan_dig(fit.surface, rig, methods[0], start_yz_m=start, check=False)
    if not exported.feasible:  # before the baselines are planned: nothing is written anyway
        raise PlanError(f"{exported.method.upper()} dig infeasible after {exported.evaluations} "
                        f"evaluations; nothing exported: "
                        + describe_violations(exported.constraints, exported.violated))
    ty = exported.series["teeth_y_m"]
    dig_warnings = check_dig(cloud, exported.start.y_m, (float(ty.min()), float(ty.max())), rig)
    plans = [exported] + [plan_dig(fit.surface, rig, m, start_yz_m=start, check=False) for m in methods[1:]]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # the plans were made on the fitted surface (one fit for every method): report that fit
    entries = [dataclasses.replace(p, surface_fit=fit).to_json_dict() for p in plans]
    doc = entries[0] if len(entries) == 1 else {"exported": exported.method, "plans": entries}
    doc["scan"] = {**cloud.to_dict(), "dig_warnings": dig_warnings}
    (out / "plan.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    exported.profile.write_csv(out / "setpoints.csv")
    written = ["plan.json", "setpoints.csv"]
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
        print(f"{p.method}: {'feasible' if p.feasible else 'INFEASIBLE (' + ', '.join(p.violated) + ')'}, "
              f"J = {p.J:.4f}, V = {p.V_m3:.4f} m^3 (fill {p.fill_factor:.1%}), t_f = {p.t_f_s:.2f} s, "
              f"E_per = {p.E_per_kWh_m3:.4f} kWh/m^3, {p.evaluations} evaluations in {p.solve_time_s:.3f} s, "
              f"start y = {p.start.y_m:.3f} m, z = {p.start.z_m:.3f} m ({p.start.source})")
    for w in dig_warnings:
        print(f"warning: {w}")
    print(f"wrote {', '.join(str(out / w) for w in written)}")
    return 0
