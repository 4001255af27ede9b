"""Commissioning figures: `hil link probe` against the emulated PLC and against a preset-shaped
independent PLC (libmodbus, tests/data/core_plc.c), and the cost of opening `fmu:` in a fresh
interpreter with the lazy link table versus with every built-in link imported (as before it)."""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

OPEN_FMU = """
import sys, time
{pre}
from hil.rig import load_rig
from plc_interface.link import open_link
rig = load_rig()
t = time.perf_counter()
open_link("fmu:", rig)
print(time.perf_counter() - t, int("pymodbus" in sys.modules), int("can" in sys.modules))
"""
EAGER = "import plc_interface.modbus_link, plc_interface.canopen_link  # what the old registry did"


def _fresh(code: str) -> tuple[float, int, int]:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, check=True)
    t, pm, can = out.stdout.split()
    return float(t), int(pm), int(can)


def _open_cost(n: int) -> tuple[list[float], list[float]]:
    lazy, eager = [], []
    for _ in range(n):  # interleaved, so that machine load hits both alike
        lazy.append(_fresh(OPEN_FMU.format(pre="")))
        # The eager variant times the imports the old registry made inside open_link.
        eager.append(_fresh(OPEN_FMU.format(pre="").replace("t = time.perf_counter()\n",
                                                            f"t = time.perf_counter()\n{EAGER}\n")))
    assert all(pm == 0 and c == 0 for _t, pm, c in lazy)
    return [t for t, *_ in lazy], [t for t, *_ in eager]


def _probe_times(n: int) -> dict[str, list[float]]:
    from fmu.build import ensure_fmu
    from hil.rig import load_rig
    from plc_interface.emulated_plc import EmulatedPLC
    from plc_interface.fmu_link import fmu_fault_mask, fmu_plant_factory
    from plc_interface.probe import probe

    rig = load_rig()
    out: dict[str, list[float]] = {"emulated PLC (pymodbus), default map": [], "libmodbus PLC, preset s7-mb-server": []}
    plc = EmulatedPLC(rig, fmu_plant_factory(rig, str(ensure_fmu()), None, None), plant_fault_mask=fmu_fault_mask()).start()
    try:
        for _ in range(n):
            r = probe(plc.url, rig)
            assert r.best is not None and r.best.registers["cycle_counter"] == 11
            out["emulated PLC (pymodbus), default map"].append(r.elapsed_s)
    finally:
        plc.stop()
    cc = shutil.which("gcc") or shutil.which("cc")
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "core_plc"
        subprocess.run([cc, "-O1", "-o", str(exe), str(ROOT / "tests/data/core_plc.c"), "-lmodbus", "-lm"], check=True)
        proc = subprocess.Popen([str(exe), "0", "table=holding", "fb=4", "unit=255", "spunit=counts"],
                                stdout=subprocess.PIPE, text=True)
        try:
            port = int(proc.stdout.readline().split()[1])
            for _ in range(n):
                r = probe(f"modbus-tcp://127.0.0.1:{port}?unit=255", rig)
                assert r.best is not None and r.best.name == "preset:s7-mb-server"
                out["libmodbus PLC, preset s7-mb-server"].append(r.elapsed_s)
        finally:
            proc.kill()
            proc.wait(5)
    return out


def run(quick: bool = False) -> str:
    n = 2 if quick else 5
    lazy, eager = _open_cost(n)
    probes = _probe_times(n)
    lines = [
        "## Commissioning: probe time, cost of opening `fmu:`",
        "",
        f"`hil link probe` (scan of holding and input 0..199, six samples 40 ms apart, candidate maps scored), "
        f"{n} runs each:",
        "",
        "| device | median s | max s |",
        "|---|---|---|",
    ]
    for name, ts in probes.items():
        lines.append(f"| {name} | {statistics.median(ts):.2f} | {max(ts):.2f} |")
    lines += [
        "",
        f"`open_link(\"fmu:\")` in a fresh interpreter, {n} runs, interleaved:",
        "",
        "| registry | median s | pymodbus / python-can imported |",
        "|---|---|---|",
        f"| lazy table (now) | {statistics.median(lazy):.3f} | no / no |",
        f"| every built-in link imported (before) | {statistics.median(eager):.3f} | yes / yes |",
        f"| ratio | {statistics.median(eager) / statistics.median(lazy):.1f}x | |",
    ]
    return "\n".join(lines) + "\n"
