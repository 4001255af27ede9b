"""What the live view adds to a cycle, and what exporting a long recording takes.

Live view: the recorder's cost per 10 ms cycle (setpoint + feedback + timing, flushes included,
as in the recorder benchmark) without a live view, with one nobody watches, with one viewer that
reads everything, and with one viewer that subscribed and then stopped reading (a frozen
Foxglove tab): the SDK must drop messages for it, not delay the cycle. Target: ≤ 2 % of 10 ms.

Export: a synthetic recording of 1 hour at 100 Hz (10 min with --quick), exported to each format
in a fresh process (time and peak RSS of that process, reading included). Target: ≤ 30 s,
memory bounded.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_recorder import _record
from logs.live import LiveView

ROOT = Path(__file__).resolve().parents[1]


class _Viewer(threading.Thread):
    def __init__(self, port: int, read: bool):
        super().__init__(daemon=True)
        self.port, self.read, self.received = port, read, 0
        self.ready, self.stop = threading.Event(), threading.Event()

    def run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        import websockets

        async with websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"],
                                      max_queue=16 if not self.read else None) as ws:
            chans = {}
            while len(chans) < 5:
                m = json.loads(await ws.recv())
                if m.get("op") == "advertise":
                    chans.update({c["topic"]: c["id"] for c in m["channels"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": cid} for i, cid in enumerate(chans.values(), 1)]}))
            self.ready.set()
            while not self.stop.is_set():
                if self.read:
                    try:
                        await asyncio.wait_for(ws.recv(), 0.1)
                        self.received += 1
                    except TimeoutError:
                        pass
                else:
                    await asyncio.sleep(0.1)  # subscribed, reading nothing


def _live_costs(cycles: int, rounds: int) -> list[tuple[str, np.ndarray, int, int]]:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in ("no live view", "live view, no viewer", "live view, 1 viewer reading",
                     "live view, 1 viewer not reading"):
            costs, sent, got = [], 0, 0
            for r in range(rounds):
                live = viewer = None
                if case != "no live view":
                    live = LiveView(0)
                if case.endswith("reading"):
                    viewer = _Viewer(live.port, read=not case.endswith("not reading"))
                    viewer.start()
                    viewer.ready.wait(10)
                try:
                    c, _ = _record(Path(tmp) / f"live{r}.mcap", cycles, 100, live=live)
                    costs.append(c)
                    if viewer is not None:
                        time.sleep(0.5)
                        got += viewer.received
                    sent += live.messages_sent if live else 0
                finally:
                    if viewer is not None:
                        viewer.stop.set()
                        viewer.join(5)
                    if live is not None:
                        live.close()
            out.append((case, np.concatenate(costs), sent, got))
    return out


# Peak RSS from /proc (VmHWM, reset by exec); ru_maxrss would carry the parent's peak over.
_HWM = "int([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1])"
_EXPORT_CHILD = f"""
import sys, time
from logs.export import export_recording
t = time.perf_counter()
paths = export_recording(sys.argv[1], sys.argv[2], sys.argv[3])
print(time.perf_counter() - t, {_HWM}, sum(p.stat().st_size for p in paths))
"""


def _export_costs(seconds: float) -> tuple[list[tuple[str, float, float, float]], float, float, int]:
    from logs.synthetic import Response, record_synthetic_run, synthetic_profile

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        rec_path = Path(tmp) / "long.mcap"
        t0 = time.perf_counter()
        record_synthetic_run(rec_path, synthetic_profile(seconds), Response())
        t_rec = time.perf_counter() - t0
        size = rec_path.stat().st_size
        base = _child_rss_baseline()
        for fmt in ("parquet", "mf4", "csv"):
            r = subprocess.run([sys.executable, "-c", _EXPORT_CHILD, str(rec_path), fmt, str(Path(tmp) / fmt)],
                               capture_output=True, text=True, cwd=ROOT, check=True)
            secs, rss_kb, out_bytes = r.stdout.split()
            rows.append((fmt, float(secs), float(rss_kb) / 1024, int(out_bytes) / 2**20))
    return rows, t_rec, base, size


def _child_rss_baseline() -> float:
    """Peak RSS (MiB) of a process that only imports the exporter and its libraries."""
    r = subprocess.run([sys.executable, "-c", f"import logs.export, pyarrow.parquet, asammdf; print({_HWM})"],
                       capture_output=True, text=True, cwd=ROOT, check=True)
    return float(r.stdout) / 1024


def run(quick: bool = False) -> str:
    cycles, rounds = (2000, 2) if quick else (6000, 3)
    live = _live_costs(cycles, rounds)
    base_med = float(np.median(live[0][1]))
    lines = [
        "## Live view and export",
        "",
        f"### Live view: recorder cost per 10 ms cycle ({rounds} × {cycles} cycles, 3 messages a cycle, "
        "flush every 100 cycles; `python -m benchmarks interchange`)",
        "",
        "| case | median (µs) | p99 (µs) | max (µs) | median added to the cycle (µs, % of 10 ms) | messages sent / received |",
        "|---|---|---|---|---|---|",
    ]
    for case, c, sent, got in live:
        med, p99, mx = (float(np.median(c)) * 1e6, float(np.percentile(c, 99)) * 1e6, float(c.max()) * 1e6)
        added = med - base_med * 1e6
        lines.append(f"| {case} | {med:.1f} | {p99:.1f} | {mx:.0f} | {added:+.1f} ({added / 1e4 * 100:+.2f} %) | "
                     f"{sent if sent else '–'} / {got if got else '–'} |")
    lines += ["", "The viewer that stops reading gets messages only until the SDK's per-viewer backlog (1024 "
              "messages) fills; after that the oldest are dropped, and the cycle cost stays that of a "
              "reading viewer (the table's last row).", ""]
    seconds = 600.0 if quick else 3600.0
    rows, t_rec, base, size = _export_costs(seconds)
    lines += [
        f"### Export of a {seconds / 60:.0f}-minute recording at 100 Hz ({int(seconds * 100)} cycles, "
        f"{size / 2**20:.0f} MiB MCAP, written in {t_rec:.1f} s)",
        "",
        "Each export in a fresh process, reading the recording included; peak RSS of that process "
        f"(importing the libraries alone: {base:.0f} MiB).",
        "",
        "| format | time (s) | peak RSS (MiB) | output (MiB) |",
        "|---|---|---|---|",
    ]
    for fmt, secs, rss, out_mib in rows:
        lines.append(f"| {fmt} | {secs:.1f} | {rss:.0f} | {out_mib:.0f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
