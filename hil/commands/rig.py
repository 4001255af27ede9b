"""`hil rig show [--rig FILE]` and `hil rig check FILE`."""

from __future__ import annotations

from hil.rig import load_rig


def register(sub) -> None:
    p = sub.add_parser("rig", help="show or check a rig file")
    rs = p.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    show = rs.add_parser("show", help="print the effective rig (default merged with FILE) as TOML")
    show.add_argument("--rig", metavar="FILE", help="rig file (default: the embedded rig)")
    show.set_defaults(func=_show)
    check = rs.add_parser("check", help="validate a rig file; exit 0 if it is usable")
    check.add_argument("file", metavar="FILE")
    check.set_defaults(func=_check)


def _show(args) -> int:
    rig = load_rig(args.rig)
    print(f"# effective rig from {rig.source}")
    print(rig.to_toml())
    return 0


def _check(args) -> int:
    rig = load_rig(args.file)
    print(f"{rig.source}: OK (sha256 {rig.sha256[:12]})")
    return 0
