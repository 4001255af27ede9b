"""`hil surface [CLOUD] [--rig FILE] [--k K] [--out DIR]`: read a point cloud (default: the bundled
sample pile), crop it by the rig's [surface] box, fit the PRS surface for every k of the rig's
grid (Eq. 2-5), print the table (R^2 of Eq. 26, hold-out R^2, RMSE, fit time) with the chosen k
and why, and write DIR/surface.json plus the Fig. 9 and Fig. 10 style PNGs."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from planner.errors import UserError, shown

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("surface", help="fit the pile surface to a point cloud (grid search over k)",
                       description=__doc__)
    p.add_argument("cloud", nargs="?", metavar="CLOUD",
                   help="point cloud (.las .laz .ply .pcd .xyz .csv .txt .npy .npz); default: the "
                        "bundled sample pile")
    p.add_argument("--rig", metavar="FILE", help="rig file (default: the embedded rig)")
    p.add_argument("--k", type=int, metavar="K",
                   help="write the surface of this order instead of the rule's choice (added to the grid)")
    p.add_argument("--out", metavar="DIR", default="out/surface", help="output folder (default: %(default)s)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNGs (faster)")
    p.set_defaults(func=run)


def run(args) -> int:
    # imported here, not at module level: every `hil` command registers this module, and the
    # fit's scipy import is only needed when a surface is fitted (as in hil/commands/plan.py)
    from hil.rig import load_rig
    from planner.cloud import crop_to_rig, read_cloud, sample_pile_path
    from planner.prs import grid_search

    rig = load_rig(args.rig)
    sp = rig.surface
    path = Path(args.cloud) if args.cloud else sample_pile_path()
    label = shown(path) if args.cloud else f"{path.name} (bundled sample pile)"
    raw = read_cloud(path)
    pts = crop_to_rig(raw, sp, str(path))
    k_grid = tuple(sp.k_grid)
    if args.k is not None:
        if not 1 <= args.k <= 16:
            raise UserError(f"--k {args.k}: the order must be between 1 and 16")
        k_grid = tuple(sorted(set(k_grid) | {args.k}))
    grid = grid_search(pts, k_grid, sp.holdout_fraction, sp.r2_gain_min, source=str(path))
    k_out = args.k if args.k is not None else grid.chosen_k
    print(f"{label}: {len(raw)} points, {len(pts)} in the crop box x {list(sp.crop_x_m)}, "
          f"y {list(sp.crop_y_m)}, z {list(sp.crop_z_m)} m")
    print(grid.format_table())
    if args.k is not None:
        print(f"writing k = {args.k} as asked (--k)")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = grid.to_dict()
    doc.update({
        "source": str(path), "n_points_raw": int(len(raw)), "n_points": int(len(pts)),
        "crop": {"x_m": list(sp.crop_x_m), "y_m": list(sp.crop_y_m), "z_m": list(sp.crop_z_m)},
        "k": k_out, "k_from": "--k" if args.k is not None else "rule",
        "surface": grid.fit(k_out).surface.to_dict(), "rig": rig.source, "rig_sha256": rig.sha256,
    })
    (out / "surface.json").write_text(json.dumps(doc, indent=1) + "\n")
    written = [out / "surface.json"]
    if not args.no_figures:
        from planner.surface_figures import fig9, fig10

        name = shown(path.name)  # matplotlib cannot draw the surrogates of a non-UTF-8 name
        written.append(fig9(pts, grid, out / "fig9_surface_residual.png",
                            title=f"PRS surface and absolute residual for each k: {name}"))
        written.append(fig10(grid, out / "fig10_r2_time.png",
                             title=f"R² and fit time against k ({name}); chosen k = {grid.chosen_k}"))
    for w in written:
        print(f"wrote {w}")
    return 0
