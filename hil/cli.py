"""The `hil` command line. Each subcommand lives in its own module under `hil/commands/` and
registers itself with `register(subparsers)`; errors a user can act on print one message and
exit 2, a failed check exits 1."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from planner.errors import UserError

# Modules under hil.commands, each with register(subparsers). Keep one line per module.
COMMANDS = [
    "rig",
    "surface",
    "pile",
    "fmu",
    "plan",
    "run",
    "demo",
    "report",
    "compare",
    "export",
    "campaign",
    "emulate_plc",
    "emulate_drives",
    "link",
    "faults",
    "proxy",
    "identify",
]


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("shovel-hil")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop rig of the unmanned electric shovel: plan a dig from a "
        "point cloud, stream it to a PLC or the FMU plant, record and compare.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("--version", action="version", version=f"hil (shovel-hil) {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"hil.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # A file name that is not UTF-8 reaches print() as surrogates: shown escaped, not a traceback.
    for stream in (sys.stdout, sys.stderr):
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # A file or folder the command could not read or write: the message names it (-vv: the traceback).
        logging.getLogger(__name__).debug("%s failed", args.command, exc_info=True)
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
