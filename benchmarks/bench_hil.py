"""The whole rig: a dig through the `fmu:` link as fast as possible (plan + loop + recording +
report), real time at 100 Hz through the emulated PLC over Modbus TCP, real time at 1 kHz through
`fmu:`, and what the recording costs a cycle (the same lock-step run with and without it)."""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def _ms(x: float) -> str:
    return f"{x * 1e3:.3f} ms"


def run(quick: bool = False) -> str:
    from fmu.plant import ensure_fmu
    from hil.commands.demo import free_port, start_emulated_plc, stop_process
    from hil.runner import Runner
    from hil.scenario import load_scenario
    from hil.session import make_plan, run_session
    from plc_interface.link import open_link

    ensure_fmu()
    load0 = os.getloadavg()[0]
    reps = 3 if quick else 10
    base = load_scenario(None)
    lines = ["## HIL runner", ""]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # 1. The whole job as fast as possible, planning included.
        whole, loop_only = [], []
        for i in range(reps):
            t0 = time.perf_counter()
            planned = make_plan(base, tmp / f"fast{i}")
            t1 = time.perf_counter()
            res = run_session(replace(base, realtime=False), tmp / f"fast{i}", planned=planned, progress=False)
            t2 = time.perf_counter()
            assert res.run.outcome == "finished", res.run.message
            whole.append(t2 - t0)
            loop_only.append(t2 - t1)
        planned = make_plan(base, tmp / "plan")
        dig_s = planned.profile.duration_s
        lines += [
            f"A whole dig ({dig_s:.1f} s planned + {base.settle_s:g} s settle, 10 ms cycle) through `fmu:` as fast "
            f"as possible, median of {reps}: **{statistics.median(whole):.2f} s** for plan + loop + recording + "
            f"report (target ≤ 5 s); loop + recording + report alone {statistics.median(loop_only):.2f} s.",
            "",
        ]

        # 2. Recording cost: the same lock-step loop at 1 ms with and without a recorder.
        from logs.recorder import Recorder

        def loop(recorder) -> float:
            with open_link("fmu:", base.rig, surface=planned.surface, start_yz_m=planned.start_yz_m,
                           cycle_s=0.001) as link:
                r = Runner(link, planned.profile, cycle_s=0.001, realtime=False, settle_s=0.0, recorder=recorder,
                           progress=False)
                t0 = time.perf_counter()
                res = r.run()
                assert res.outcome == "finished", res.message
                return (time.perf_counter() - t0) / max(res.cycles, 1)

        without, with_rec = [], []
        for i in range(max(3, reps // 2)):
            without.append(loop(None))
            with Recorder(tmp / f"cost{i}.mcap", {}) as rec:
                with_rec.append(loop(rec))
        w0, w1 = statistics.median(without), statistics.median(with_rec)
        lines += [
            f"Recording cost, lock-step `fmu:` loop at a 1 ms cycle: {w0 * 1e6:.1f} µs a cycle without the "
            f"recorder, {w1 * 1e6:.1f} µs with it: **{(w1 - w0) * 1e6:.1f} µs a cycle = "
            f"{(w1 - w0) / 0.001 * 100:.1f} % of 1 ms, {(w1 - w0) / 0.01 * 100:.2f} % of 10 ms** (target ≤ 5 %).",
            "",
            "| run (real time) | cycles | lateness p50 | p99 | max | overruns | target |",
            "|---|---|---|---|---|---|---|",
        ]

        # 3. Real time at 100 Hz through the emulated PLC (its own process) over Modbus TCP.
        port = free_port()
        proc, log_file = start_emulated_plc(tmp, None, planned.surface, planned.start_yz_m, port)
        try:
            sc = replace(base, link=f"modbus-tcp://127.0.0.1:{port}", realtime=True)
            res = run_session(sc, tmp / "modbus", planned=planned, progress=False)
        finally:
            stop_process(proc)
            log_file.close()
        t = res.run.timing_summary()
        rtt = res.run.work_s
        lines.append(f"| emulated PLC, Modbus TCP, 10 ms | {t['cycles']} | {_ms(t['lateness_p50_s'])} | "
                     f"{_ms(t['lateness_p99_s'])} | {_ms(t['lateness_max_s'])} | {t['overruns']} | p99 ≤ 1 ms, no overrun |")
        modbus_work = (float(np.median(rtt)), float(np.percentile(rtt, 99)))

        # 4. Real time at 1 kHz through fmu:.
        sc = replace(base, cycle_s=0.001, realtime=True)
        res = run_session(sc, tmp / "khz", planned=planned, progress=False)
        t = res.run.timing_summary()
        lines.append(f"| `fmu:`, 1 ms | {t['cycles']} | {_ms(t['lateness_p50_s'])} | {_ms(t['lateness_p99_s'])} | "
                     f"{_ms(t['lateness_max_s'])} | {t['overruns']} | p99 ≤ 0.5 ms |")
        lines += [
            "",
            f"Work of one Modbus cycle (write setpoints + heartbeat + read feedback): median "
            f"{_ms(modbus_work[0])}, p99 {_ms(modbus_work[1])}, against the PLC's 10 ms.",
            "",
            f"Load average when the benchmark started: {load0:.2f} (2 cores; other work on the machine shows "
            "up in max lateness and overruns).",
        ]
    return "\n".join(lines)
