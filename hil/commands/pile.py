"""`hil pile generate --seed N --out FILE [--set NAME=VALUE ...] [--truth JSON]`: write a generated
pile scan (planner.pile_gen) in the format FILE's suffix names, for trying the planner on piles it
has never seen. The line printed (and --truth's JSON) gives the generator's toe, crest and face."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from planner.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("pile", help="generate pile scans (seeded, deterministic) for trying the planner")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    g = verbs.add_parser("generate", help="write one generated pile scan")
    g.add_argument("--seed", type=int, required=True, help="pile number (same seed, same points)")
    g.add_argument("--out", required=True, metavar="FILE",
                   help="output cloud (.ply .pcd .xyz .csv .txt .npy .npz .las .laz)")
    g.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a drawn parameter, e.g. --set face_deg=45 --set toe_y_m=2.4")
    g.add_argument("--truth", metavar="JSON", help="also write the drawn parameters and the truth here")
    g.set_defaults(func=run)


def _overrides(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise UserError(f"--set {item!r}: expected NAME=NUMBER, e.g. --set face_deg=45") from None
    return out


def run(args) -> int:
    from planner.pile_gen import describe, generate_scan, pile_spec, write_scan

    scan = generate_scan(pile_spec(args.seed, **_overrides(args.set)))
    path = write_scan(scan, args.out)
    if args.truth:
        doc = {"spec": dataclasses.asdict(scan.spec), "truth": dataclasses.asdict(scan.truth),
               "points": int(scan.points.shape[0]), "dust_points": scan.dust_points, "cloud": str(path)}
        Path(args.truth).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {path}: {describe(scan)}")
    return 0
