"""`hil fmu build [--out DIR] [--fmi 2|3]` and `hil fmu validate [FMU]`."""

from __future__ import annotations

import zipfile
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("fmu", help="build or validate the ShovelDrive FMU (the plant)")
    fs = p.add_subparsers(dest="fmu_command", metavar="ACTION", required=True)
    b = fs.add_parser("build", help="build ShovelDrive.fmu with gcc; prints its path as the last line")
    b.add_argument("--out", metavar="DIR", default=None, help="output directory (default: build/fmu)")
    b.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version: 2 (ShovelDrive.fmu, default) or 3 (ShovelDrive-fmi3.fmu)")
    b.set_defaults(func=_build)
    v = fs.add_parser("validate", help="check an FMU with fmpy's validator; exit 1 if it finds problems")
    v.add_argument("fmu", metavar="FMU", nargs="?", default=None, help="the FMU (default: build it first)")
    v.set_defaults(func=_validate)


def _build(args) -> int:
    from fmu.build import build_fmu, default_out_dir

    path = build_fmu(Path(args.out) if args.out else default_out_dir(), fmi_version=args.fmi)
    print(path.resolve())
    return 0


def _validate(args) -> int:
    from fmpy.validation import validate_fmu

    from fmu.build import ensure_fmu
    from fmu.plant import PlantError

    path = Path(args.fmu) if args.fmu else ensure_fmu()
    if not path.is_file():
        raise PlantError(f"{path}: FMU not found")
    try:
        problems = validate_fmu(str(path))
    except (OSError, zipfile.BadZipFile) as exc:  # fmpy opens the file before it checks anything
        raise PlantError(f"{path}: not a readable FMU: {exc}") from None
    for problem in problems:
        print(problem)
    print(f"{path}: {'no problems found' if not problems else f'{len(problems)} problem(s)'}")
    return 1 if problems else 0
