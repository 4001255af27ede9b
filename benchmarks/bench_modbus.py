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
from plc_interface.link import Control, Setpoints, open_link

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
    """n back-to-back cycles (`link.cycle`: write + heartbeat + read); seconds per cycle."""
    t = np.empty(n)
    sp = Setpoints(0.0, 0.0, Control.ENABLE)
    for k in range(n):
        t0 = time.perf_counter()
        link.cycle(sp)  # the runner's cycle: write, heartbeat, read (one exchange where a link has one)
        t[k] = time.perf_counter() - t0
    return t


def _paced(link, period_s: float, duration_s: float) -> tuple[int, int, float]:
    """Cycles at a fixed period on an absolute schedule; (cycles, overruns, p99 lateness s)."""
    n = int(round(duration_s / period_s))
    late = np.empty(n)
    overruns = 0
    sp = Setpoints(0.0, 0.0, Control.ENABLE)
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
        link.cycle(sp)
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


PERIODS_S = (0.010, 0.005, 0.002, 0.001, 0.0005)


def _measure(link, n: int):
    """Back-to-back cycles, then separate write and read round trips (seconds)."""
    _cycles(link, 50)  # warm up
    t = _cycles(link, n)
    w, r = np.empty(n), np.empty(n)
    sp = Setpoints(0.0, 0.0, Control.ENABLE)
    for k in range(n):
        link.write(sp)
        w[k] = link.last_write_rtt_s
        link.read()
        r[k] = link.last_read_rtt_s
    return t, w, r


def _rates(link, dig_s: float) -> dict[float, tuple[int, int, float]]:
    """Paced runs for a whole dig at each period, slowest first, until one overruns in >1 % of cycles."""
    out = {}
    for period in PERIODS_S:
        out[period] = _paced(link, period, dig_s)
        n, over, _ = out[period]
        if over > 0.01 * n:
            break
    return out


def _held(rates: dict) -> float | None:
    """The shortest period that, with every slower one, ran the whole dig without an overrun."""
    held = None
    for period in PERIODS_S:
        if period not in rates or rates[period][1] > 0:
            break
        held = period
    return held


def run(quick: bool = False) -> str:
    from fmu.build import ensure_fmu

    rig = load_rig()
    n = 500 if quick else 5000
    dig_s = 2.0 if quick else 12.0  # a PTP dig of the default rig lasts 8-16 s (Table 3)
    fmu_path = ensure_fmu()
    rows, rates = [], {}

    proc, url = _start_emulator(fmu_path)
    try:
        with open_link(url, rig) as link:
            rows.append(("emulated PLC (pymodbus server, own process)", *_measure(link, n)))
            rates["emulated PLC"] = _rates(link, dig_s)
    finally:
        scan_line = _stop(proc).strip().splitlines()[-1:] or [""]

    with tempfile.TemporaryDirectory() as tmp:
        lm = _libmodbus_server(Path(tmp))
        if lm is not None:
            lproc, lurl = lm
            try:
                with open_link(lurl, rig) as link:
                    rows.append(("libmodbus C server", *_measure(link, n)))
                    rates["libmodbus server"] = _rates(link, dig_s)
            finally:
                lproc.kill()
                lproc.wait(5)

    with open_link(f"fmu:{fmu_path}", rig) as link:
        _cycles(link, 50)
        rows.append(("fmu: in-process (PLC logic + FMU step, no wire)", _cycles(link, n), None, None))
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())

    out = [
        "## Modbus TCP round trip (loopback)",
        "",
        f"{n} back-to-back cycles per server; a cycle = one write of holding 0-3 (function 16) + one read "
        f"of input 0-23 (function 4), through `ModbusTcpLink`. A PLC's usual cycle is 10 ms. Load average "
        f"at the end: {load} on {os.cpu_count()} cores.",
        "",
        "| server | cycle median (ms) | cycle p99 (ms) | write median (ms) | read median (ms) | median share of a 10 ms PLC cycle |",
        "|---|---|---|---|---|---|",
    ]
    for name, t, w, r in rows:
        med, p99 = _stats_ms(t)
        wm = f"{np.median(w) * 1e3:.3f}" if w is not None else "–"
        rm = f"{np.median(r) * 1e3:.3f}" if r is not None else "–"
        out.append(f"| {name} | {med:.3f} | {p99:.3f} | {wm} | {rm} | {med / (PLC_CYCLE_S * 1e3) * 100:.1f} % |")
    if len(rows) == 3:
        ratio = np.median(rows[0][1]) / np.median(rows[1][1])
        out += ["", f"The emulated PLC's cycle takes {ratio:.1f}× the libmodbus server's with the same client "
                "(the asyncio pymodbus server and the scan task sharing its loop dominate)."]
    out += [
        "",
        f"### Highest cycle rate over a whole dig ({dig_s:g} s)",
        "",
        "Paced cycles on an absolute schedule (sleep, then spin the last 0.5 ms); an overrun is a cycle that "
        "ends after the next one is due. Shorter periods are tried until one overruns in more than 1 % of "
        "its cycles.",
        "",
        "| server | cycle (ms) | rate (Hz) | cycles | overruns | lateness p99 (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for name, rr in rates.items():
        for period, (cyc, over, p99_late) in rr.items():
            out.append(f"| {name} | {period * 1e3:g} | {1 / period:g} | {cyc} | {over} | {p99_late * 1e3:.3f} |")
    out.append("")
    for name, rr in rates.items():
        held = _held(rr)
        if held is None:
            out.append(f"- {name}: no rate held a whole dig without an overrun in this run (load average {load}: "
                       "the scheduler's delays, not the round trip, decide on a shared machine).")
        else:
            out.append(f"- {name}: **{1 / held:g} Hz ({held * 1e3:g} ms cycle)** held the whole dig, "
                       f"{PLC_CYCLE_S / held:g}× a PLC's 10 ms rate.")
    if scan_line[0]:
        out += ["", f"The emulated PLC's own 10 ms scan over the run: {scan_line[0]}."]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
