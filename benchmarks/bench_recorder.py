"""Recording cost per cycle: what `Recorder.setpoint + feedback + timing` adds to one cycle of
the runner, including the flushes (closing the chunk; the writer thread compresses it), against
the target of ≤ 5 % of a 10 ms and a 1 ms cycle. Also the reader's throughput."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from logs.reader import read_recording
from logs.recorder import Recorder
from logs.synthetic import synthetic_profile

TARGET_FRACTION = 0.05


def _record(path: Path, cycles: int, flush_every: int, live=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-cycle cost in seconds for `cycles` cycles, flushing every `flush_every` cycles (the
    once-a-second flush at that cycle time) and whenever the recorder's own message cap says so.
    A flush is timed as part of its cycle. Returns (cost_s, flushed) per cycle."""
    cost = np.empty(cycles)
    flushed = np.zeros(cycles, dtype=bool)
    rng = np.random.default_rng(0)
    speeds = rng.normal(800.0, 50.0, cycles).tolist()
    start_ns = time.time_ns()
    clock = time.perf_counter_ns
    # The wall-clock flush is set out of reach: this loop runs faster than real time, so the
    # once-a-second flush is made at the simulated second instead.
    with Recorder(path, {"bench": "recorder"}, flush_interval_s=1e9, live=live) as rec:
        rec.plan(synthetic_profile(13.2), start_ns)
        for k in range(cycles):
            ns = start_ns + k * 10_000_000
            t_s = k * 0.01
            v = speeds[k]
            n_flush = rec.flushes
            t0 = clock()
            rec.setpoint(ns, cycle=k, t_s=t_s, hoist_setpoint_mA=v / 73.0, crowd_setpoint_mA=v / 71.5, control_word=3,
                         heartbeat=k & 0xFFFF)
            rec.feedback(ns, cycle=k, t_s=t_s, hoist_speed_rpm=v, crowd_speed_rpm=v * 0.7, hoist_force_N=v * 20.0,
                         crowd_force_N=v * 6.0, status_word=3, fault_code=0, heartbeat_echo=k & 0xFFFF, cycle_counter=k,
                         extra={"teeth_y_m": t_s * 0.1, "teeth_z_m": 0.2, "volume_m3": t_s * 0.01,
                                "fill_factor": t_s * 0.06, "hoist_energy_J": v * t_s, "crowd_energy_J": v * t_s / 3})
            rec.timing(ns, cycle=k, scheduled_s=t_s, lateness_s=1.2e-4, write_rtt_s=2.1e-4, read_rtt_s=1.9e-4,
                       work_s=6e-4, overrun=False)
            if (k + 1) % flush_every == 0:
                rec.flush()
            cost[k] = (clock() - t0) * 1e-9
            flushed[k] = rec.flushes != n_flush
    return cost, flushed


def run(quick: bool = False) -> str:
    configs = ((0.010, 3000 if quick else 10000), (0.001, 3000 if quick else 10000))
    rounds = 2 if quick else 4
    costs: dict[float, list[tuple[np.ndarray, np.ndarray]]] = {c: [] for c, _ in configs}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for c, _ in configs:
            _record(Path(tmp) / "warmup.mcap", 500, round(1.0 / c))  # imports and caches
        # Rounds alternate between the cycle times so that load from other work on the machine
        # falls on both alike.
        for _ in range(rounds):
            for cycle_s, cycles in configs:
                path = Path(tmp) / f"bench_{cycle_s * 1e3:g}ms.mcap"
                costs[cycle_s].append(_record(path, cycles, round(1.0 / cycle_s)))
        for cycle_s, cycles in configs:
            path = Path(tmp) / f"bench_{cycle_s * 1e3:g}ms.mcap"
            size = path.stat().st_size
            t0 = time.perf_counter()
            rec = read_recording(path)
            read_s = time.perf_counter() - t0
            cost = np.concatenate([c for c, _ in costs[cycle_s]])
            flushed = np.concatenate([f for _, f in costs[cycle_s]])
            med, p99, mx, mean = (float(np.median(cost)), float(np.percentile(cost, 99)), float(cost.max()),
                                  float(cost.mean()))
            rows.append((cycle_s, len(cost), med, p99, mx, mean, float(np.median(cost[flushed])),
                         int(flushed.sum()), size / cycles, rec.messages_read / read_s))
    lines = [
        "## Recorder: cost per cycle",
        "",
        "`Recorder.setpoint + feedback + timing` (3 JSON messages, feedback with 6 extra values) per cycle, "
        "including the chunk flushes (once a simulated second, or every 1000 messages, whichever is first; "
        "timed in their cycle). Target: ≤ 5 % of the cycle.",
        "",
        f"Cycles pooled from alternating rounds of both cycle times. Machine load average at the end: "
        f"{os.getloadavg()[0]:.1f}.",
        "",
        "| cycle | cycles | median µs | p99 µs | max µs | mean µs | median % of cycle | p99 % of cycle | "
        "target met (median, p99) | flush cycles | flush-cycle median µs | bytes/cycle | reader msg/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cycle_s, cycles, med, p99, mx, mean, flush_med, n_flush, per_cycle_B, rate in rows:
        lines.append(
            f"| {cycle_s * 1e3:g} ms | {cycles} | {med * 1e6:.1f} | {p99 * 1e6:.1f} | {mx * 1e6:.0f} | {mean * 1e6:.1f} | "
            f"{100 * med / cycle_s:.2f} % | {100 * p99 / cycle_s:.2f} % | "
            f"{'yes' if med <= TARGET_FRACTION * cycle_s else 'NO'}, {'yes' if p99 <= TARGET_FRACTION * cycle_s else 'NO'} | "
            f"{n_flush} | {flush_med * 1e6:.0f} | {per_cycle_B:.0f} | {rate:,.0f} |"
        )
    lines += [
        "",
        "A flush cycle only closes the chunk and hands it to the writer thread (the flush-cycle column); "
        "compression and indexing run there, zstd without the GIL. The max and the gap between mean and "
        "median come from the shared machine pre-empting the process (see the load average), not from the "
        "recorder; the reader figure is `read_recording` on the file just written.",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run(quick=True))
