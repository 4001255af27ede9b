"""`hil rig show [--rig FILE]`, `hil rig check FILE` and `hil rig presets [NAME]`."""

from __future__ import annotations

from hil.rig import PRESET_PREFIX, load_rig, preset_names, preset_summary, preset_text


def register(sub) -> None:
    p = sub.add_parser("rig", help="show or check a rig file")
    rs = p.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    show = rs.add_parser("show", help="print the effective rig (default merged with FILE) as TOML")
    show.add_argument("--rig", metavar="FILE", help="rig file (default: the embedded rig)")
    show.set_defaults(func=_show)
    check = rs.add_parser("check", help="validate a rig file; exit 0 if it is usable")
    check.add_argument("file", metavar="FILE")
    check.set_defaults(func=_check)
    pre = rs.add_parser("presets", help="list the shipped PLC presets (use as --rig preset:NAME), or print one")
    pre.add_argument("name", nargs="?", metavar="NAME", help="print this preset's TOML (a fragment to copy)")
    pre.set_defaults(func=_presets)


def _show(args) -> int:
    rig = load_rig(args.rig)
    print(f"# effective rig from {rig.source}")
    print(rig.to_toml())
    return 0


def _check(args) -> int:
    rig = load_rig(args.file)
    print(f"{rig.source}: OK (sha256 {rig.sha256[:12]})")
    return 0


def _presets(args) -> int:
    if args.name:
        text = preset_text(args.name)
        load_rig(PRESET_PREFIX + args.name)  # a shipped preset must load; say so here if it does not
        print(text, end="")
        return 0
    for name in preset_names():
        print(f"{PRESET_PREFIX}{name:<22} {preset_summary(name)}")
    print("use: --rig preset:NAME (or copy `hil rig presets NAME` into your rig file); docs/presets.md")
    return 0
