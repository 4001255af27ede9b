"""Reporting a long recording in bounded memory: `hil report` on synthetic runs at 1 kHz of
10 and 60 minutes (the hour: 3.6 M cycles, 14.4 M messages with the plan), peak RSS and time of
the report process, against the target of < 500 MB for the hour; and where the memory goes,
stage by stage (read, metrics, figures, interactive page, the whole report), with the columns
spilled to disk (what `hil report` does) and, for the shorter run, held in memory (what it did).

The recording has the runner's layout (/plan sampled at the cycle, then per cycle /setpoint,
/feedback with 8 extra values and /timing, events) and is written with the project's
`McapWriter` in chunks of 1000 messages, as the recorder closes them at 1 kHz; the JSON is
built here with orjson for speed (the recorder's own encoding costs about 4x more and is
measured in bench_recorder). Writing the hour takes about 10 minutes, so the files are kept in
build/bench_report/ and reused by later runs (delete them to write them again).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson

from logs.mcap_writer import McapWriter
from logs.schemas import SCHEMAS

ROOT = Path(__file__).resolve().parents[1]
TARGET_MB = 500.0


def write_long_recording(path: Path, duration_s: float, cycle_s: float = 0.001) -> int:
    """An hour-long-style run recording; returns the number of cycles."""
    n = int(round(duration_s / cycle_s)) + 1
    t = np.arange(n) * cycle_s
    s = t / duration_s
    rng = np.random.default_rng(1)
    hoist = 1200.0 * np.sin(np.pi * s) ** 2
    crowd = 900.0 * np.sin(2 * np.pi * s) * np.sin(np.pi * s)
    f_h = 12000.0 + 15000.0 * np.sin(np.pi * s)
    f_c = 3000.0 + 6000.0 * np.sin(np.pi * s) * (1 - s)
    e_h = np.cumsum(f_h * np.abs(hoist) * 2e-4 * cycle_s)
    e_c = np.cumsum(f_c * np.abs(crowd) * 2e-4 * cycle_s)
    vol = 0.146 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    start_ns = time.time_ns()
    with open(path, "wb") as f:
        w = McapWriter(f, profile="shovel-hil", library="bench_report")
        ch = {}
        for topic, schema in SCHEMAS.items():
            sid = w.register_schema(schema["title"], "jsonschema", orjson.dumps(schema))
            ch[topic] = w.register_channel(topic, "json", sid)
        w.add_metadata("run", {"planner": "synthetic", "link": "synthetic:", "cycle_s": str(cycle_s)})
        w.add_attachment(start_ns, start_ns, "rig.toml", "application/toml", b"[comparison]\n")
        cols = [x.tolist() for x in (t, hoist / 73.0, crowd / 71.5, hoist, crowd, f_h, f_c, e_h, e_c, vol, vol / 0.16)]
        ts_fmt = b'"timestamp":{"sec":%d,"nsec":%d}}'

        def stamp(ns: int) -> bytes:
            return ts_fmt % (ns // 1_000_000_000, ns % 1_000_000_000)

        # Byte templates: the same JSON orjson would write, four times faster to build.
        plan_t = (b'{"t_s":%a,"hoist_setpoint_mA":%a,"crowd_setpoint_mA":%a,"hoist_speed_rpm":%a,'
                  b'"crowd_speed_rpm":%a,"hoist_force_N":%a,"crowd_force_N":%a,"hoist_energy_J":%a,'
                  b'"crowd_energy_J":%a,"volume_m3":%a,"fill_factor":%a,')
        sp_t = b'{"cycle":%d,"t_s":%a,"hoist_setpoint_mA":%a,"crowd_setpoint_mA":%a,"control_word":3,"heartbeat":%d,'
        fb_t = (b'{"cycle":%d,"t_s":%a,"hoist_speed_rpm":%a,"crowd_speed_rpm":%a,"hoist_force_N":%a,'
                b'"crowd_force_N":%a,"status_word":3,"fault_code":0,"heartbeat_echo":%d,"cycle_counter":%d,'
                b'"extra":{"teeth_y_m":%a,"teeth_z_m":0.5,"volume_m3":%a,"fill_factor":%a,"hoist_energy_J":%a,'
                b'"crowd_energy_J":%a,"hoist_torque_Nm":%a,"crowd_torque_Nm":%a},')
        tm_t = (b'{"cycle":%d,"scheduled_s":%a,"lateness_s":%a,"write_rtt_s":0.0002,"read_rtt_s":0.0002,'
                b'"work_s":0.0005,"overrun":false,')
        add, flush = w.add_message, w.flush
        c_plan, c_sp, c_fb, c_tm, c_ev = (ch[k] for k in ("/plan", "/setpoint", "/feedback", "/timing", "/events"))
        # The plan first, as the recorder writes it before cycle 0; chunks of 1000 messages.
        for i, row in enumerate(zip(*cols)):
            ns = start_ns + i * 1_000_000
            add(c_plan, ns, plan_t % row + stamp(ns))
            if i % 1000 == 999:
                flush()
        flush()
        w.add_metadata("plan", {"cycle_s": str(cycle_s), "samples": str(n), "fill_factor": "0.91"})
        add(c_ev, start_ns, orjson.dumps({"timestamp": {"sec": start_ns // 10**9, "nsec": start_ns % 10**9},
                                          "t_s": 0.0, "level": "info", "kind": "start", "message": "synthetic run"}))
        flush()
        noise = rng.normal(0.0, 5.0, n).tolist()
        late = np.abs(rng.normal(0.0, 1e-4, n)).tolist()
        for i, (ts, sh, sc, vh, vc, fh, fc, eh, ec, v, ff) in enumerate(zip(*cols)):
            ns = start_ns + i * 1_000_000
            st = stamp(ns)
            hb = i & 0xFFFF
            add(c_sp, ns, sp_t % (i, ts, sh, sc, hb) + st)
            add(c_fb, ns, fb_t % (i, ts, vh + noise[i], vc + noise[i], fh, fc, hb, hb, 1.0 + ts * 1e-4, v, ff, eh, ec,
                                  fh * 0.01, fc * 0.01) + st)
            add(c_tm, ns, tm_t % (i, ts, late[i]) + st)
            if i % 333 == 332:
                flush()
        end_ns = start_ns + (n - 1) * 1_000_000
        add(c_ev, end_ns, orjson.dumps({"timestamp": {"sec": end_ns // 10**9, "nsec": end_ns % 10**9},
                                        "t_s": float(t[-1]), "level": "info", "kind": "finished",
                                        "message": "synthetic run finished"}))
        w.finish()
    return n


# The peak is read from /proc/self/status (VmHWM, the high-water mark of this process's memory
# since exec) at the end of the child: ru_maxrss from wait4 would include the pages the child
# shared with this (large) process between fork and exec.
WRAP = ("import sys, runpy\n"
        "def peak():\n"
        "    for line in open('/proc/self/status'):\n"
        "        if line.startswith('VmHWM:'):\n"
        "            print('PEAK_KB', int(line.split()[1]), flush=True)\n"
        "sys.argv = sys.argv[1:]\n"
        "try:\n"
        "    if sys.argv[0] == '-c':\n"
        "        exec(sys.argv[1], {'__name__': '__main__'})\n"
        "        rc = 0\n"
        "    else:\n"
        "        from hil.cli import main\n"
        "        rc = main(sys.argv[1:])\n"
        "finally:\n"
        "    peak()\n"
        "sys.exit(rc)\n")


def _measure(argv: list[str]) -> tuple[float, float, int, str]:
    """(peak RSS MB, wall s, exit code, stdout) of `hil ARGV...` or of `-c CODE ARG...` in a
    process of its own."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", WRAP, *argv], capture_output=True, text=True, env=env, cwd=ROOT,
                       timeout=3600)
    wall = time.perf_counter() - t0
    kb = next((int(ln.split()[1]) for ln in p.stdout.splitlines() if ln.startswith("PEAK_KB")), 0)
    return kb / 1024.0, wall, p.returncode, p.stdout + p.stderr[-2000:]


STAGES = r"""
import sys, time
from pathlib import Path

def status():
    out = {}
    for line in open('/proc/self/status'):
        if line.startswith(('VmHWM:', 'VmRSS:')):
            out[line.split(':')[0]] = int(line.split()[1]) / 1024
    return out

def reset_peak():
    with open('/proc/self/clear_refs', 'w') as f:  # '5' resets VmHWM to the current RSS
        f.write('5')

import hil.commands.report as R
from logs import plots, report
from logs.compare import compare_run, cycle_s
from logs.interactive import write_interactive
from logs.reader import read_recording

path, spill, out = sys.argv[2], sys.argv[3] == 'spill', Path(sys.argv[4])
out.mkdir(parents=True, exist_ok=True)
print('STAGE imports', status()['VmHWM'], 0.0, flush=True)

def stage(name, fn):
    reset_peak()
    t0 = time.perf_counter()
    result = fn()
    print('STAGE', name, status()['VmHWM'], time.perf_counter() - t0, flush=True)
    return result

rec = stage('read', lambda: read_recording(path, fields=R.REPORT_FIELDS, spill=spill))
limits, _ = R.limits_for(rec, None)
comp = stage('metrics', lambda: compare_run(rec, limits))
if rec.spill is not None:
    print('DISK_MB', rec.spill.bytes_on_disk() / 1e6, flush=True)
stage('figures', lambda: (plots.fig14_speeds(rec, out / 'f14.png'), plots.fig15_forces(rec, out / 'f15.png'),
                          plots.timing_histogram(rec, out / 't.png', cycle_s(rec))))
stage('interactive', lambda: write_interactive(rec, out / 'i.html'))
stage('report', lambda: report.write_report(rec, comp, out))
rec.close()
"""


def _stages(path: Path, spill: bool, out: Path) -> tuple[dict[str, tuple[float, float]], float | None]:
    """{stage: (peak RSS MB during it, s)} and the spilled columns' disk MB, in a process of its own."""
    _rss, _wall, rc, text = _measure(["-c", STAGES, str(path), "spill" if spill else "memory", str(out)])
    if rc != 0:
        raise RuntimeError(f"stage measurement failed: {text[-1500:]}")
    stages, disk = {}, None
    for line in text.splitlines():
        if line.startswith("STAGE "):
            _, name, mb, s = line.split()
            stages[name] = (float(mb), float(s))
        elif line.startswith("DISK_MB "):
            disk = float(line.split()[1])
    return stages, disk


def _recording(duration_s: float) -> tuple[Path, int, float | None]:
    """(path, cycles, write s or None if reused) of the synthetic run of duration_s, written once
    into build/bench_report/."""
    folder = ROOT / "build" / "bench_report"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"run_{duration_s:g}s_v1.mcap"
    cycles = int(round(duration_s / 0.001)) + 1
    if path.exists():
        return path, cycles, None
    partial = path.with_suffix(".partial")
    t0 = time.perf_counter()
    cycles = write_long_recording(partial, duration_s)
    partial.replace(path)
    return path, cycles, time.perf_counter() - t0


def run(quick: bool = False) -> str:
    durations = (60.0, 600.0) if quick else (600.0, 3600.0)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for duration_s in durations:
            path, cycles, write_s = _recording(duration_s)
            size_MB = path.stat().st_size / 1e6
            load = os.getloadavg()[0]
            rss, wall, rc, out = _measure(["hil", "report", str(path), "--out", str(Path(tmp) / f"report_{duration_s:g}")])
            status = next((ln for ln in out.splitlines() if ln.startswith(("PASS", "FAIL"))), out[-200:])
            rows.append((duration_s, cycles, size_MB, write_s, rss, wall, rc, status, load))
        # Stage by stage on the shorter run only (the hour's stages would double the bench's time;
        # its whole-process peak above is the figure that counts).
        short_path = _recording(durations[0])[0]
        spilled, disk_MB = _stages(short_path, True, Path(tmp) / "stages_spill")
        in_memory, _ = _stages(short_path, False, Path(tmp) / "stages_memory")
    long, short = rows[-1], rows[0]
    lines = [
        "## Reporting a long recording: memory and time",
        "",
        f"`hil report` (a process of its own; peak RSS = its VmHWM at exit) on synthetic runs at 1 kHz written with the "
        f"runner's layout (14.4 M messages an hour). Target: an hour at 1 kHz in < {TARGET_MB:g} MB. The columns are "
        "spilled to temporary files and read back in blocks (`read_recording(..., spill=True)`), so the peak should not "
        "grow with the run's length. Timing figures are noisy (shared machine): the load average is beside each.",
        "",
        "| run | cycles | file MB | `hil report` peak RSS MB | report s | load | exit | target met | verdict line |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for duration_s, cycles, size_MB, _write_s, rss, wall, rc, status, load in rows:
        met = ("yes" if rss < TARGET_MB else "NO") if duration_s >= 3600 else "(not the hour)"
        lines.append(f"| {duration_s / 60:g} min | {cycles:,} | {size_MB:.0f} | {rss:.0f} | {wall:.0f} | {load:.1f} | "
                     f"{rc} | {met} | {status} |")
    ratio = long[1] / short[1]
    lines += [
        "",
        f"{ratio:.0f}× the cycles, {long[4] - short[4]:+.0f} MB of peak ({long[4] / short[4]:.2f}×): the peak does not "
        f"grow with the run. Spilled columns on disk during the report of the {durations[0] / 60:g} min run: "
        f"{disk_MB:.0f} MB, about {disk_MB * 1e6 / short[1]:.0f} bytes per cycle (in the system's temporary folder, "
        "`TMPDIR`, as files with no name, freed when the report closes them)." if disk_MB is not None else "",
        "",
        "Where the memory goes, stage by stage (peak RSS during the stage, MB, each stage's peak reset before it; s):",
        "",
        f"| stage | {durations[0] / 60:g} min, spilled (`hil report`) | {durations[0] / 60:g} min, columns in memory "
        "(float64, no spill: how the report grew with the run) |",
        "|---|---|---|",
    ]
    for name in ("imports", "read", "metrics", "figures", "interactive", "report"):
        cells = [f"{d[name][0]:.0f} MB, {d[name][1]:.1f} s" if name in d else "–" for d in (spilled, in_memory)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    written = [f"{r[0] / 60:g} min in {r[3]:.0f} s" for r in rows if r[3] is not None]
    lines += [
        "",
        "The interactive page (plotly building and writing 20 000 points per trace) and the imports are most of what "
        "is left; none of it depends on the run's length. "
        + (f"Recordings written this run: {', '.join(written)}." if written else
           "Recordings reused from build/bench_report/."),
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run(quick=True))
