"""Run the benchmarks and write their figures to benchmarks/REPORT.md."""

from __future__ import annotations

import argparse
import datetime
import importlib
import os
import pkgutil
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    names = sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([str(HERE)]) if m.name.startswith("bench_"))
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    ap.add_argument("names", nargs="*", choices=names + [[]], metavar="NAME", help=f"default: all of {', '.join(names)}")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run; figures are rougher)")
    ap.add_argument("--out", default=str(HERE / "REPORT.md"))
    args = ap.parse_args(argv)
    chosen = args.names or names
    out = Path(args.out)
    sections: dict[str, str] = {}
    for name in chosen:
        print(f"benchmark {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        sections[name] = mod.run(quick=args.quick).rstrip() + "\n"
        print(f"benchmark {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if out.exists() and args.names:
        # Keep the other benchmarks' sections when only some are rerun. Read after the run, not
        # before it, so a section that another run wrote meanwhile is kept, not reverted.
        cur = None
        for line in out.read_text().splitlines():
            if line.startswith("<!-- bench:"):
                cur = line.split(":", 1)[1].strip(" ->")
                if cur in chosen:
                    cur = None
                else:
                    sections[cur] = ""
            elif cur is not None and not line.startswith("<!-- end -->"):
                sections[cur] += line + "\n"
            elif line.startswith("<!-- end -->"):
                cur = None
    head = [
        "# Benchmark report",
        "",
        f"Written by `python -m benchmarks` on {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}. "
        "Figures are medians unless stated; ratios are measured in the same run. The machine is shared, "
        "so treat single figures as ±20 %.",
        "",
    ]
    body = []
    for name in sorted(sections):
        body += [f"<!-- bench: {name} -->", sections[name].rstrip(), "<!-- end -->", ""]
    out.write_text("\n".join(head + body))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
