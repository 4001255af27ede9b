"""OPC UA on loopback: the round trip of one cycle (write setpoints + read feedback) through
`OpcUaLink` against `hil emulate-plc --opcua` (its own process, FMU plant, 10 ms scan), in the
poll and the subscribe mode, beside the Modbus TCP link against `hil emulate-plc` measured in the
same run; asyncua driven three ways (the link's private loop thread, a loop in the caller's
thread, asyncua's sync wrapper) for the choice the link makes; and the cycle rate held over a
whole dig.
"""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys
import threading
import time

import numpy as np

from benchmarks.bench_modbus import PERIODS_S, ROOT, SPIN_S, _cycles, _held, _paced, _rates, _stats_ms, _stop
from hil.rig import load_rig
from plc_interface.link import CTRL_ENABLE, Setpoints, open_link

PLC_CYCLE_S = 0.010
TARGET_MEDIAN_MS = 2.0


def _start(fmu_path, *extra):
    cmd = [sys.executable, "-m", "hil", "emulate-plc", "--port", "0", "--fmu", str(fmu_path), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    line = proc.stdout.readline()
    m = re.search(r"serving ((?:opcua|modbus-tcp)://[^\s;]+)", line)
    if not m:
        proc.kill()
        proc.wait(5)
        raise RuntimeError(f"emulate-plc {' '.join(extra)} did not start: {line!r}")
    return proc, m.group(1)


def _interleaved(fns: dict, n: int, period_s: float | None, block: int = 25) -> dict[str, np.ndarray]:
    """Cycle durations (s) of each fn, taking turns in blocks of `block` cycles, so that a load
    that changes during the run falls on all of them alike. period_s None: back to back;
    otherwise paced on an absolute schedule (sleep, then spin the last 0.5 ms)."""
    out = {name: [] for name in fns}
    names = list(fns)
    t0 = time.perf_counter()
    k = 0
    for b in range(n // block * len(names)):
        name = names[b % len(names)]
        for _ in range(block):
            if period_s is not None:
                due = t0 + k * period_s
                while (rem := due - time.perf_counter()) > 0:
                    if rem > SPIN_S:
                        time.sleep(rem - SPIN_S)
            start = time.perf_counter()
            fns[name](k)
            out[name].append(time.perf_counter() - start)
            k += 1
    return {name: np.array(v) for name, v in out.items()}


def _raw_asyncua(endpoint: str, rig, n: int, n_paced: int) -> tuple[dict, dict]:
    """The same cycle (one Write of the 4 bench nodes, one Read of the feedback nodes) with asyncua
    driven from a loop in the caller's thread, from a loop thread of its own (what OpcUaLink does),
    and through asyncua.sync; all three connected at once and measured in turns, back to back and
    paced at 100 Hz."""
    from asyncua import Client, ua
    from asyncua import sync as ua_sync

    m = rig.opcua
    wnames = ["hoist_setpoint", "crowd_setpoint", "control_word", "heartbeat"]
    rnames = ["hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N", "status_word", "fault_code",
              "heartbeat_echo", "cycle_counter"]
    refs = [getattr(m, k) for k in wnames + rnames] + [m.extra_node(k) for k in m.extra_feedback]
    wtypes = [ua.VariantType.Float, ua.VariantType.Float, ua.VariantType.UInt16, ua.VariantType.UInt16]

    def ids(idx):
        nodes = [ua.NodeId.from_string(f"ns={idx};{r}") for r in refs]
        return nodes[:4], nodes[4:]

    def values(k):
        return [ua.Variant(v, t) for v, t in zip([0.0, 0.0, CTRL_ENABLE, k & 0xFFFF], wtypes)]

    async def cycle(c, wn, rn, k):
        await c.uaclient.write_attributes(wn, [ua.DataValue(v) for v in values(k)], ua.AttributeIds.Value)
        await c.uaclient.read_attributes(rn, ua.AttributeIds.Value)

    async def prepare(c):
        await c.connect()
        return ids(await c.get_namespace_index(m.namespace_uri))

    own = asyncio.new_event_loop()
    c1 = Client(endpoint, timeout=4)
    w1, r1 = own.run_until_complete(prepare(c1))

    loop = asyncio.new_event_loop()
    th = threading.Thread(target=loop.run_forever, daemon=True)
    th.start()

    def call(coro):
        return asyncio.run_coroutine_threadsafe(coro, loop).result()

    c2 = Client(endpoint, timeout=4)
    w2, r2 = call(prepare(c2))
    sc = ua_sync.Client(endpoint, timeout=4)
    sc.connect()
    w3, r3 = ids(sc.get_namespace_index(m.namespace_uri))
    w3, r3 = [sc.get_node(x) for x in w3], [sc.get_node(x) for x in r3]

    def sync_cycle(k):
        sc.write_values(w3, values(k))
        sc.read_values(r3)

    fns = {
        "a loop in the caller's thread, `run_until_complete`":
            lambda k: own.run_until_complete(cycle(c1, w1, r1, k)),
        "a loop thread of its own, `run_coroutine_threadsafe` (the link's way)": lambda k: call(cycle(c2, w2, r2, k)),
        "`asyncua.sync.Client`, `write_values` + `read_values`": sync_cycle,
    }
    try:
        _interleaved(fns, 50, None)  # warm up
        return _interleaved(fns, n, None), _interleaved(fns, n_paced, PLC_CYCLE_S)
    finally:
        sc.disconnect()  # also stops its own ThreadLoop
        call(c2.disconnect())
        loop.call_soon_threadsafe(loop.stop)
        th.join(5)
        loop.close()
        own.run_until_complete(c1.disconnect())
        own.close()


def run(quick: bool = False) -> str:
    from fmu.build import ensure_fmu

    rig = load_rig()
    n = 500 if quick else 3000
    dig_s = 2.0 if quick else 12.0  # a PTP dig of the default rig lasts 8-16 s (Table 3)
    fmu_path = ensure_fmu()
    rows, rates, scan_lines = [], {}, {}

    def cycle_of(link):
        def one(_k):
            link.write(sp)
            link.heartbeat()
            link.read()
        return one

    sp = Setpoints(0.0, 0.0, CTRL_ENABLE)
    proc, url = _start(fmu_path, "--opcua")
    mproc, murl = _start(fmu_path)
    try:
        # The OPC UA and the Modbus cycle in turns (blocks of 25), so the ratio is of one load.
        with open_link(f"{url}?mode=poll", rig) as link, open_link(murl, rig) as mlink:
            fns = {"OpcUaLink, poll": cycle_of(link), "ModbusTcpLink (same run, in turns)": cycle_of(mlink)}
            _interleaved(fns, 50, None)
            rows += list(_interleaved(fns, n, None).items())
            rates["OPC UA (poll)"] = _rates(link, dig_s)
            rates["Modbus TCP (same run)"] = {PERIODS_S[0]: _paced(mlink, PERIODS_S[0], dig_s)}
        with open_link(f"{url}?mode=subscribe", rig) as link:
            _cycles(link, 50)
            rows.append(("OpcUaLink, subscribe", _cycles(link, n)))
        raw, raw_paced = _raw_asyncua("opc.tcp" + url[len("opcua"):], rig, n // 2, n_paced=200 if quick else 500)
    finally:
        scan_lines["OPC UA"] = (_stop(proc).strip().splitlines() or [""])[-1]
        scan_lines["Modbus"] = (_stop(mproc).strip().splitlines() or [""])[-1]
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())

    med = {name: float(np.median(t)) for name, t in rows}
    poll_ms = med["OpcUaLink, poll"] * 1e3
    out = [
        "## OPC UA round trip (loopback)",
        "",
        f"{n} back-to-back cycles per row; a cycle = `write()` (one Write of setpoints, control word and heartbeat) "
        f"+ `heartbeat()` (rides in the write) + `read()` (poll: one Read of the 8 feedback and "
        f"{len(rig.opcua.extra_feedback)} extra nodes; subscribe: the latest data-change values, no request), "
        f"against `hil emulate-plc --opcua` in its own process (FMU plant, 10 ms scan). The poll row and the "
        f"Modbus row (`ModbusTcpLink` against `hil emulate-plc`, running beside it) take turns in blocks of 25 "
        f"cycles; the subscribe row follows. Load average at the end: {load} on {os.cpu_count()} cores.",
        "",
        "| client | cycle median (ms) | cycle p99 (ms) | median share of a 10 ms PLC cycle |",
        "|---|---|---|---|",
    ]
    for name, t in rows:
        m50, p99 = _stats_ms(t)
        out.append(f"| {name} | {m50:.3f} | {p99:.3f} | {m50 / (PLC_CYCLE_S * 1e3) * 100:.1f} % |")
    ratio = med["OpcUaLink, poll"] / med["ModbusTcpLink (same run, in turns)"]
    verdict = "meets" if poll_ms <= TARGET_MEDIAN_MS else "misses"
    out += ["", f"The OPC UA poll cycle takes **{ratio:.2f}×** the Modbus TCP cycle measured in this run "
            f"({poll_ms:.3f} ms against {med['ModbusTcpLink (same run, in turns)'] * 1e3:.3f} ms); it {verdict} the 2 ms "
            f"target. The subscribe cycle takes {med['OpcUaLink, subscribe'] / med['OpcUaLink, poll']:.2f}× the "
            "poll cycle (one request instead of two)."]
    out += ["", "### Driving asyncua from a synchronous runner (the link's choice)", "",
            "The same Write + Read with asyncua's client and no link code around it; the three clients are "
            "connected at once and take turns in blocks of 25 cycles (a changing load falls on all alike), back "
            "to back and paced at 100 Hz (cycles spaced by sleeps, as the runner does):", "",
            "| asyncua driven from | back to back median (ms) | p99 (ms) | paced at 100 Hz median (ms) | p99 (ms) |",
            "|---|---|---|---|---|"]
    for name, t in raw.items():
        m50, p99 = _stats_ms(t)
        pm, pp = _stats_ms(raw_paced[name])
        out.append(f"| {name} | {m50:.3f} | {p99:.3f} | {pm:.3f} | {pp:.3f} |")
    out += ["", "A loop thread costs two thread wake-ups more per request than the caller's loop; but paced, "
            "the caller's thread is the one that sleeps and spins between cycles and must then wake for the "
            "answer, and on a loaded machine that costs more. The link uses the loop thread (it also keeps "
            "keep-alive and subscription notifications running between cycles)."]
    out += [
        "",
        f"### Cycle rate over a whole dig ({dig_s:g} s): OPC UA poll, and Modbus TCP at 100 Hz beside it",
        "",
        "Paced cycles on an absolute schedule (as in the Modbus benchmark); an overrun is a cycle that ends after "
        "the next one is due.",
        "",
        "| link | cycle (ms) | rate (Hz) | cycles | overruns | lateness p99 (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for name, rr in rates.items():
        for period, (cyc, over, p99_late) in rr.items():
            out.append(f"| {name} | {period * 1e3:g} | {1 / period:g} | {cyc} | {over} | {p99_late * 1e3:.3f} |")
    out.append("")
    for name, rr in rates.items():
        held = _held(rr)
        hundred = rr.get(PERIODS_S[0])
        if hundred is not None:
            out.append(f"- {name}: 100 Hz over the dig: {hundred[1]} overruns in {hundred[0]} cycles "
                       f"({'held' if hundred[1] == 0 else 'not held in this run'}).")
        if held is not None:
            out.append(f"- {name}: **{1 / held:g} Hz ({held * 1e3:g} ms cycle)** held the whole dig without an overrun.")
    for name, line in scan_lines.items():
        if line:
            out.append(f"- {name} emulated PLC's own 10 ms scan over its run: {line}.")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
