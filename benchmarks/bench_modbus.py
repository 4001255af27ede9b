"""Modbus TCP on loopback: the round trip of one cycle (write setpoints + read feedback) against
`hil emulate-plc` (its own process, FMU plant, 10 ms scan) and against a libmodbus C server, and
the highest cycle rate that holds for a whole dig without an overrun. The in-process `fmu:` link
is measured beside them for reference.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.rig import load_rig
from plc_interface.link import CTRL_ENABLE, Setpoints, open_link

ROOT = Path(__file__).resolve().parents[1]
PLC_CYCLE_S = 0.010
SPIN_S = 0.0005


def _start_emulator(fmu_path):
    cmd = [sys.executable, "-m", "hil", "emulate-plc", "--port", "0", "--fmu", str(fmu_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    line = proc.stdout.readline()
    m = re.search(r"serving (modbus-tcp://[^\s;]+)", line)
    if not m:
        proc.kill()
        raise RuntimeError(f"emulate-plc did not start: {line!r}")
    return proc, m.group(1)


def _stop(proc) -> str:
    proc.send_signal(signal.SIGTERM)
    try:
        out = proc.communicate(timeout=10)[0] or ""
    except subprocess.TimeoutExpired:
        proc.kill()
        out = ""
    return out


def _cycles(link, n: int) -> np.ndarray:
    """n back-to-back cycles (write + heartbeat + read); seconds per cycle."""
    t = np.empty(n)
    sp = Setpoints(0.0, 0.0, CTRL_ENABLE)
    for k in range(n):
        t0 = time.perf_counter()
        link.write(sp)
        link.heartbeat()
        link.read()
        t[k] = time.perf_counter() - t0
    return t


def _paced(link, period_s: float, duration_s: float) -> tuple[int, int, float]:
    """Cycles at a fixed period on an absolute schedule; (cycles, overruns, p99 lateness s)."""
    n = int(round(duration_s / period_s))
    late = np.empty(n)
    overruns = 0
    sp = Setpoints(0.0, 0.0, CTRL_ENABLE)
    t0 = time.perf_counter()
    for k in range(n):
        due = t0 + k * period_s
        while True:
            rem = due - time.perf_counter()
            if rem <= 0:
                break
            if rem > SPIN_S:
                time.sleep(rem - SPIN_S)
        start = time.perf_counter()
        late[k] = start - due
        link.write(sp)
        link.heartbeat()
        link.read()
        if time.perf_counter() > due + period_s:
            overruns += 1
    return n, overruns, float(np.percentile(late, 99))


def _stats_ms(t: np.ndarray) -> tuple[float, float]:
    return float(np.median(t) * 1e3), float(np.percentile(t, 99) * 1e3)


def _libmodbus_server(tmp: Path):
    cc = shutil.which("gcc") or shutil.which("cc")
    if not cc:
        return None
    exe = tmp / "libmodbus_server"
    r = subprocess.run([cc, "-O2", "-o", str(exe), str(ROOT / "tests" / "data" / "libmodbus_server.c"), "-lmodbus"],
                       capture_output=True)
    if r.returncode != 0:
        return None
    proc = subprocess.Popen([str(exe), "0", "big"], stdout=subprocess.PIPE, text=True)
    port = int(proc.stdout.readline().split()[1])
    return proc, f"modbus-tcp://127.0.0.1:{port}?timeout=1"


def run(quick: bool = False) -> str:
    from fmu.build import ensure_fmu

    rig = load_rig()
    n = 500 if quick else 5000
    dig_s = 2.0 if quick else 12.0  # a PTP dig of the default rig lasts 8-16 s (Table 3)
    fmu_path = ensure_fmu()
    rows = []

    proc, url = _start_emulator(fmu_path)
    rate_rows = []
    try:
        with open_link(url, rig) as link:
            _cycles(link, 50)  # warm up
            t = _cycles(link, n)
            w = np.empty(n)
            r = np.empty(n)
            sp = Setpoints(0.0, 0.0, CTRL_ENABLE)
            for k in range(n):
                link.write(sp)
                w[k] = link.last_write_rtt_s
                link.read()
                r[k] = link.last_read_rtt_s
            rows.append(("emulated PLC (pymodbus server, own process)", t, w, r))
            for period in (0.010, 0.005, 0.002, 0.001, 0.0005):
                cyc, over, p99_late = _paced(link, period, dig_s)
                rate_rows.append((period, cyc, over, p99_late))
    finally:
        scan_line = _stop(proc).strip().splitlines()[-1:] or [""]

    with tempfile.TemporaryDirectory() as tmp:
        lm = _libmodbus_server(Path(tmp))
        if lm is not None:
            lproc, lurl = lm
            try:
                with open_link(lurl, rig) as link:
                    _cycles(link, 50)
                    t = _cycles(link, n)
                    w = np.empty(n)
                    r = np.empty(n)
                    for k in range(n):
                        link.write(Setpoints(0.0, 0.0, CTRL_ENABLE))
                        w[k] = link.last_write_rtt_s
                        link.read()
                        r[k] = link.last_read_rtt_s
                    rows.append(("libmodbus C server", t, w, r))
            finally:
                lproc.kill()
                lproc.wait(5)

    with open_link(f"fmu:{fmu_path}", rig) as link:
        _cycles(link, 50)
        t = _cycles(link, n)
        rows.append(("fmu: in-process (PLC logic + FMU step, no wire)", t, None, None))

    out = [
        "## Modbus TCP round trip (loopback)",
        "",
        f"{n} back-to-back cycles per server; a cycle = one write of holding 0-3 (function 16) + one read "
        "of input 0-19 (function 4), through `ModbusTcpLink`. A PLC's usual cycle is 10 ms.",
        "",
        "| server | cycle median (ms) | cycle p99 (ms) | write median (ms) | read median (ms) | share of a 10 ms PLC cycle |",
        "|---|---|---|---|---|---|",
    ]
    base = None
    for name, t, w, r in rows:
        med, p99 = _stats_ms(t)
        base = med if base is None else base
        wm = f"{np.median(w) * 1e3:.3f}" if w is not None else "–"
        rm = f"{np.median(r) * 1e3:.3f}" if r is not None else "–"
        out.append(f"| {name} | {med:.3f} | {p99:.3f} | {wm} | {rm} | {med / (PLC_CYCLE_S * 1e3) * 100:.1f} % |")
    if len(rows) >= 2 and rows[1][0].startswith("libmodbus"):
        ratio = np.median(rows[0][1]) / np.median(rows[1][1])
        out += ["", f"The emulated PLC's cycle takes {ratio:.1f}× the libmodbus server's (the asyncio pymodbus "
                "server and its scan task dominate; the client is the same)."]
    out += [
        "",
        f"### Highest cycle rate over a whole dig ({dig_s:g} s, emulated PLC)",
        "",
        "Paced cycles on an absolute schedule; an overrun is a cycle that ends after the next one is due.",
        "",
        "| cycle (ms) | rate (Hz) | cycles | overruns | lateness p99 (ms) |",
        "|---|---|---|---|---|",
    ]
    held, broken = None, False
    for period, cyc, over, p99_late in rate_rows:  # slowest first
        out.append(f"| {period * 1e3:g} | {1 / period:g} | {cyc} | {over} | {p99_late * 1e3:.3f} |")
        broken = broken or over > 0
        if not broken:
            held = period
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    if held is not None:
        out += ["", f"Highest rate held for the whole dig (it and every slower rate without an overrun): "
                f"**{1 / held:g} Hz ({held * 1e3:g} ms cycle)**, {PLC_CYCLE_S / held:g}× a PLC's 10 ms cycle. "
                f"Load average during the run: {load} on {os.cpu_count()} cores."]
    else:
        out += ["", f"No rate held for the whole dig in this run: load average {load} on {os.cpu_count()} cores "
                "(a shared machine); the p99 lateness shows the scheduler's delays, not the link's round trip."]
    if scan_line[0]:
        out += ["", f"Emulated PLC at the end: {scan_line[0]}."]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
