"""OPC UA on loopback: the cycle the runner makes (`link.cycle`: write setpoints + heartbeat +
read feedback) through `OpcUaLink` against `hil emulate-plc --opcua` (its own process, FMU plant,
10 ms scan), in the poll and the subscribe mode, beside the Modbus TCP link against
`hil emulate-plc`, all three measured in turns in the same run; where the poll cycle's time goes
(the same Write + Read driven four ways through the link's own client); the CPU time one cycle
costs the bench and the PLC; and 100 Hz held over a whole dig.
"""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys
import time

import numpy as np

from benchmarks.bench_modbus import PERIODS_S, ROOT, SPIN_S, _held, _paced, _stats_ms, _stop
from hil.rig import load_rig
from plc_interface.link import Control, Setpoints, open_link

PLC_CYCLE_S = 0.010
TARGET_MEDIAN_MS = 2.0
SP = Setpoints(0.0, 0.0, Control.ENABLE)
POLL, SUBSCRIBE, MODBUS = "OpcUaLink, poll", "OpcUaLink, subscribe", "ModbusTcpLink"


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


def _interleaved(fns: dict, n: int, period_s: float | None, block: int = 25,
                 lateness: dict | None = None) -> dict[str, np.ndarray]:
    """Cycle durations (s) of each fn, taking turns in blocks of `block` cycles, so that a load
    that changes during the run falls on all of them alike. period_s None: back to back;
    otherwise paced on an absolute schedule from each block's start (sleep, then spin the last
    0.5 ms), and each cycle's start behind its schedule goes into `lateness` (name -> list)."""
    out = {name: [] for name in fns}
    names = list(fns)
    k = 0
    for b in range(n // block * len(names)):
        name = names[b % len(names)]
        t0 = time.perf_counter()  # each block on its own schedule: one link's stall is not the next one's
        for i in range(block):
            due = None
            if period_s is not None:
                due = t0 + i * period_s
                while (rem := due - time.perf_counter()) > 0:
                    if rem > SPIN_S:
                        time.sleep(rem - SPIN_S)
            start = time.perf_counter()
            fns[name](k)
            out[name].append(time.perf_counter() - start)
            if due is not None and lateness is not None:
                lateness.setdefault(name, []).append(start - due)
            k += 1
    return {name: np.array(v) for name, v in out.items()}


def _paced_in_turns(fns: dict, period_s: float, dig_s: float) -> dict[str, tuple[int, int, float]]:
    """Each fn paced at period_s for a whole dig, the links taking turns in blocks of 100 cycles
    (1 s at 100 Hz): (cycles, overruns, p99 lateness s) per fn. An overrun is a cycle that ends
    after the next one is due, as in bench_modbus's `_paced`."""
    late: dict[str, list] = {}
    durations = _interleaved(fns, int(round(dig_s / period_s)), period_s, block=100, lateness=late)
    out = {}
    for name, d in durations.items():
        lt = np.array(late[name])
        out[name] = (len(d), int(np.sum(lt + d > period_s)), float(np.percentile(lt, 99)))
    return out


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process (all its threads), from /proc."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _cpu_per_cycle(fn, n: int, server_pid: int) -> tuple[float, float]:
    """CPU time (s) one cycle costs this process (link and its loop thread) and the server
    process, less what the server spends scanning on its own (measured idle before)."""
    idle_s = 1.0
    s0 = _cpu_s(server_pid)
    time.sleep(idle_s)
    scan_cpu_per_s = (_cpu_s(server_pid) - s0) / idle_s
    c0, s0, t0 = time.process_time(), _cpu_s(server_pid), time.perf_counter()
    for k in range(n):
        fn(k)
    wall = time.perf_counter() - t0
    return (time.process_time() - c0) / n, max(0.0, _cpu_s(server_pid) - s0 - scan_cpu_per_s * wall) / n


def _ways(link) -> dict:
    """The poll cycle's Write + Read through the link's own client and prebuilt requests, four
    ways: what the link does, and three steps back to what it did before."""
    from asyncua import ua

    loop, session = link._loop, link.client.uaclient.session
    wparams, rparams = link._write_req.Parameters, link._read_req.Parameters
    wids = [wv.NodeId for wv in wparams.NodesToWrite]
    rids = [rv.NodeId for rv in rparams.NodesToRead]

    def hand_over(coro):
        return asyncio.run_coroutine_threadsafe(coro, loop).result(5)

    async def in_turn():
        await session.write(wparams)
        return await session.read(rparams)

    async def gathered():
        return await asyncio.gather(session.write(wparams), session.read(rparams))

    def two_hand_overs(_k):  # the link before: per call nodes and data values, two hand-overs
        dvs = [ua.DataValue(ua.Variant(wv.Value.Value.Value, wv.Value.Value.VariantType)) for wv in wparams.NodesToWrite]
        hand_over(session.write_attributes(wids, dvs, ua.AttributeIds.Value))
        hand_over(session.read_attributes(rids, ua.AttributeIds.Value))

    return {
        "the link: one hand-over, Write and Read sent back to back, one wake-up (`link.cycle`)": lambda k: link.cycle(SP),
        "one hand-over, both requests at once with asyncio.gather (asyncua's coroutine API)":
            lambda k: hand_over(gathered()),
        "one hand-over, Write then Read awaited in turn": lambda k: hand_over(in_turn()),
        "two hand-overs (`run_coroutine_threadsafe` per request), requests built per call (the link before)":
            two_hand_overs,
    }


def _faster(link, at_100hz, dig_s: float) -> dict:
    """Paced runs over a dig at the shorter periods, after the 100 Hz one, until one overruns
    in more than 1 % of its cycles (as bench_modbus's `_rates`)."""
    out = {PERIODS_S[0]: at_100hz}
    for period in PERIODS_S[1:]:
        cycles, overruns, _late = out[min(out)]  # the shortest period run so far
        if overruns > 0.01 * cycles:
            break
        out[period] = _paced(link, period, dig_s)
    return out


def run(quick: bool = False) -> str:
    from fmu.build import ensure_fmu

    rig = load_rig()
    n = 600 if quick else 3000
    dig_s = 2.0 if quick else 12.0  # a PTP dig of the default rig lasts 8-16 s (Table 3)
    fmu_path = ensure_fmu()
    procs = {}
    try:
        procs[POLL] = _start(fmu_path, "--opcua")
        procs[SUBSCRIBE] = _start(fmu_path, "--opcua")
        procs[MODBUS] = _start(fmu_path)
        urls = {POLL: procs[POLL][1] + "?mode=poll", SUBSCRIBE: procs[SUBSCRIBE][1] + "?mode=subscribe",
                MODBUS: procs[MODBUS][1]}
        # Three PLCs, so a subscription's publishing does not load the PLC the poll link reads.
        links = {name: open_link(url, rig) for name, url in urls.items()}
        for link in links.values():
            link.open()
        try:
            fns = {name: (lambda k, lk=link: lk.cycle(SP)) for name, link in links.items()}
            _interleaved(fns, 75, None)  # warm up
            cycles = _interleaved(fns, n, None)
            ways = _ways(links[POLL])
            _interleaved(ways, 50, None)
            ways_t = _interleaved(ways, n // 2, None)
            cpu = {name: _cpu_per_cycle(fns[name], n // 3, procs[name][0].pid) for name in links}
            hundred = _paced_in_turns(fns, PERIODS_S[0], dig_s)
            faster = _faster(links[POLL], hundred[POLL], dig_s)
        finally:
            for link in links.values():
                link.close()
    finally:
        scans = {name: (_stop(proc).strip().splitlines() or [""])[-1] for name, (proc, _u) in procs.items()}
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return _report(rig, n, dig_s, load, cycles, ways_t, cpu, hundred, faster, scans)


def _report(rig, n, dig_s, load, cycles, ways_t, cpu, hundred, faster, scans) -> str:
    med = {name: float(np.median(t)) * 1e3 for name, t in cycles.items()}
    n_read = 8 + len(rig.opcua.extra_feedback)
    out = [
        "## OPC UA cycle (loopback)",
        "",
        f"{n} back-to-back cycles per row, the three links taking turns in blocks of 25 cycles (a load that "
        f"changes falls on all alike). A cycle is `link.cycle()`, what the runner calls: the setpoints, control "
        f"word and heartbeat written, the feedback read. Poll: one Write and one Read of {n_read} nodes sent back "
        "to back on the secure channel, one wait for both answers. Subscribe: the Write; the feedback is the "
        "latest data-change notification (publishing every "
        f"{rig.opcua.publishing_interval_s * 1e3:g} ms). Modbus: `ModbusTcpLink` against `hil emulate-plc`. Each "
        "link has its own emulated PLC in its own process (FMU plant, 10 ms scan). "
        f"Load average at the end: {load} on {os.cpu_count()} cores.",
        "",
        "| link | cycle median (ms) | p99 (ms) | CPU per cycle, bench (µs) | CPU per cycle, PLC (µs) |",
        "|---|---|---|---|---|",
    ]
    for name, t in cycles.items():
        m50, p99 = _stats_ms(t)
        c_bench, c_plc = cpu[name]
        out.append(f"| {name} | {m50:.3f} | {p99:.3f} | {c_bench * 1e6:.0f} | {c_plc * 1e6:.0f} |")
    poll = med[POLL]
    verdict = "meets" if poll <= TARGET_MEDIAN_MS else "misses"
    out += ["", f"The OPC UA poll cycle takes **{poll:.3f} ms** median, {poll / med[MODBUS]:.2f}× the Modbus TCP "
            f"cycle of this run ({med[MODBUS]:.3f} ms); it {verdict} the {TARGET_MEDIAN_MS:g} ms target. The "
            f"subscribe cycle takes {med[SUBSCRIBE]:.3f} ms ({med[SUBSCRIBE] / poll:.2f}× poll) with feedback up to "
            "one publishing interval older. CPU per cycle is the process's CPU time over a third of the cycles "
            "(the PLC's own scanning, measured idle for 1 s before, taken off)."]
    out += ["", "### Where the poll cycle's time goes", "",
            "The same Write + Read (the link's prebuilt requests, the link's client and loop thread) driven four "
            "ways, in turns in blocks of 25:", "",
            "| driven as | median (ms) | p99 (ms) |", "|---|---|---|"]
    for name, t in ways_t.items():
        m50, p99 = _stats_ms(t)
        out.append(f"| {name} | {m50:.3f} | {p99:.3f} |")
    out += [
        "",
        f"### 100 Hz over a whole dig ({dig_s:g} s), and faster for the poll link",
        "",
        "Paced cycles on an absolute schedule; an overrun is a cycle that ends after the next one is due. At "
        "100 Hz the three links take turns in blocks of 100 cycles (1 s) until each has run a whole dig; the "
        "poll link's faster rates follow, alone.",
        "",
        "| link | cycle (ms) | rate (Hz) | cycles | overruns | lateness p99 (ms) |",
        "|---|---|---|---|---|---|",
    ]
    rows = [(name, PERIODS_S[0], r) for name, r in hundred.items()]
    rows += [(POLL, period, r) for period, r in faster.items() if period != PERIODS_S[0]]
    for name, period, (cyc, over, p99_late) in rows:
        out.append(f"| {name} | {period * 1e3:g} | {1 / period:g} | {cyc} | {over} | {p99_late * 1e3:.3f} |")
    out.append("")
    for name, (cyc, over, _l) in hundred.items():
        out.append(f"- {name}: 100 Hz over the dig: {over} overruns in {cyc} cycles "
                   f"({'held' if over == 0 else 'not held in this run'}).")
    held = _held(faster)
    if held is not None:
        out.append(f"- {POLL}: **{1 / held:g} Hz ({held * 1e3:g} ms cycle)** held the whole dig without an overrun.")
    for name, line in scans.items():
        if line:
            out.append(f"- The emulated PLC of {name}, its own 10 ms scan over the run: {line}.")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
