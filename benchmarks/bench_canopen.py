"""CANopen link round trip over python-can's virtual bus against the emulated CiA 402 drives
(FMU plant behind them, all in this process), and the highest cycle rate that holds for a whole
dig, beside a PLC's usual 10 ms cycle."""

from __future__ import annotations

import itertools
import os
import time

import numpy as np

from hil.rig import load_rig
from hil.runner import Runner
from planner.profile import SetpointProfile
from planner.signal import rpm_to_mA
from plc_interface.cia402_drive import EmulatedDrives
from plc_interface.link import open_link

PLC_CYCLE_S = 0.010
_ch = itertools.count()


class _Bench:
    """Plant + emulated drives + open link on a fresh virtual channel."""

    def __init__(self, fmu_path, rig, step_s: float):
        from fmu.plant import ShovelPlant

        self.plant = ShovelPlant(fmu_path, rig, step_s=step_s)
        channel = f"bench-canopen-{os.getpid()}-{next(_ch)}"
        self.emu = EmulatedDrives(rig, self.plant, channel=channel)
        self.emu.start()
        self.link = open_link(f"canopen://virtual/{channel}", rig)
        self.link.open()

    def close(self) -> None:
        self.link.close()
        self.emu.stop()
        self.plant.close()


class _Collect:
    """Keeps what the runner records about timing and events."""

    def __init__(self):
        self.work, self.write, self.read, self.missed = [], [], [], 0

    def timing(self, log_ns, **row):
        self.work.append(row["work_s"])
        self.write.append(row["write_rtt_s"])
        self.read.append(row["read_rtt_s"])

    def event(self, log_ns, kind, message, **kw):
        self.missed += kind == "missed_cycle"

    def setpoint(self, *a, **k): ...
    def feedback(self, *a, **k): ...


def _plant_step_s(fmu_path, rig, n: int) -> np.ndarray:
    from fmu.plant import ShovelPlant

    t = np.empty(n)
    with ShovelPlant(fmu_path, rig, step_s=PLC_CYCLE_S) as plant:
        plant.set_inputs(10.0, 8.0, enable=True)
        for k in range(n):
            t0 = time.perf_counter()
            plant.step()
            t[k] = time.perf_counter() - t0
    return t


def dig_profile(rig, duration_s: float, cycle_s: float) -> SetpointProfile:
    """A dig-shaped setpoint table: each motor speed a smooth bell (the derivative of the
    Eq. 8 quintic, 30 s^2 (1 - s)^2), hoist to 1000 rpm, crowd to 700 rpm."""
    t = np.arange(0.0, duration_s + cycle_s / 2, cycle_s)
    s = t / duration_s
    bell = 16.0 * s**2 * (1.0 - s) ** 2  # peak 1 at s = 0.5
    h_rpm, c_rpm = 1000.0 * bell, 700.0 * bell
    cols = {
        "time_s": t,
        "hoist_setpoint_mA": rpm_to_mA(h_rpm, rig.signal.hoist_full_scale_rpm, rig.signal),
        "crowd_setpoint_mA": rpm_to_mA(c_rpm, rig.signal.crowd_full_scale_rpm, rig.signal),
        "hoist_speed_rpm": h_rpm, "crowd_speed_rpm": c_rpm,
        "hoist_force_N": np.zeros_like(t), "crowd_force_N": np.zeros_like(t),
    }
    return SetpointProfile(cols, cycle_s, {"method": "bench bell"})


def _dig(fmu_path, rig, cycle_s: float, duration_s: float, realtime: bool, rec: _Collect):
    bench = _Bench(fmu_path, rig, cycle_s)
    try:
        runner = Runner(bench.link, dig_profile(rig, duration_s, PLC_CYCLE_S), cycle_s=cycle_s,
                        realtime=realtime, settle_s=0.0, recorder=rec, watchdog_s=rig.plc.watchdog_s,
                        progress=False)
        result = runner.run()
        return result, bench.emu.plant_error
    finally:
        bench.close()


def _ms(x) -> str:
    return f"{x * 1e3:.3f}"


def run(quick: bool = False) -> str:
    from fmu.build import ensure_fmu

    fmu_path = ensure_fmu()
    rig = load_rig()
    dig_s = 2.0 if quick else 12.0  # a PTP dig of the default rig lasts 8-16 s (Table 3)
    n_digs = 1 if quick else 4

    rec = _Collect()
    outcomes = []
    for _ in range(n_digs):
        res, err = _dig(fmu_path, rig, PLC_CYCLE_S, dig_s, realtime=False, rec=rec)
        outcomes.append(res.outcome if err is None else f"{res.outcome} (plant: {err})")
    cyc, wr, rd = np.array(rec.work), np.array(rec.write), np.array(rec.read)
    # Reference in the same run: the same digs through the in-process fmu: link (no bus).
    ref = _Collect()
    for _ in range(n_digs):
        with open_link("fmu:", rig) as fmu_link:
            Runner(fmu_link, dig_profile(rig, dig_s, PLC_CYCLE_S), cycle_s=PLC_CYCLE_S, realtime=False,
                   settle_s=0.0, recorder=ref, watchdog_s=rig.plc.watchdog_s, progress=False).run()
    ref_work = np.array(ref.work)
    step = _plant_step_s(fmu_path, rig, len(cyc))
    med, p99 = np.median(cyc), np.percentile(cyc, 99)
    step_med = np.median(step)

    out = [
        "## CANopen link round trip (virtual bus, emulated CiA 402 drives)",
        "",
        f"{len(cyc)} cycles: {n_digs} dig(s) of {dig_s:g} s (a dig-shaped profile, hoist to 1000 rpm, "
        "crowd to 700 rpm) streamed by the rig's `Runner` as fast as possible through "
        "`canopen://virtual/…` (outcomes: " + ", ".join(sorted(set(outcomes))) + "). A cycle = `write` "
        "(two RPDOs: controlword, vl target velocity, heartbeat counter) + `heartbeat` (the CANopen "
        "heartbeat frame, at most every watchdog/4) + `read` (SYNC, then the four TPDOs: statusword, "
        "velocity actual, torque actual, error code; heartbeat echo, cycle counter). The emulated drives "
        "step the FMU plant once per SYNC in their own receive thread, so a cycle includes one plant "
        "step (10 ms of plant time). The virtual bus has no bit time: on a 500 kbit/s bus add about "
        "1.5 ms of frames per cycle (docs/canopen.md). A PLC's usual cycle is 10 ms.",
        "",
        "| measure | median (ms) | p99 (ms) | max (ms) | share of a 10 ms PLC cycle (median, p99) |",
        "|---|---|---|---|---|",
        f"| cycle (write + heartbeat + read) | {_ms(med)} | {_ms(p99)} | {_ms(cyc.max())} | "
        f"{med / PLC_CYCLE_S:.1%}, {p99 / PLC_CYCLE_S:.1%} |",
        f"| write (queue two RPDOs) | {_ms(np.median(wr))} | {_ms(np.percentile(wr, 99))} | {_ms(wr.max())} | – |",
        f"| read (SYNC to the last TPDO) | {_ms(np.median(rd))} | {_ms(np.percentile(rd, 99))} | {_ms(rd.max())} | – |",
        f"| FMU plant step alone (same run) | {_ms(step_med)} | {_ms(np.percentile(step, 99))} | "
        f"{_ms(step.max())} | – |",
        f"| `fmu:` link cycle, same digs (no bus; reference) | {_ms(np.median(ref_work))} | "
        f"{_ms(np.percentile(ref_work, 99))} | {_ms(ref_work.max())} | "
        f"{np.median(ref_work) / PLC_CYCLE_S:.1%}, {np.percentile(ref_work, 99) / PLC_CYCLE_S:.1%} |",
        "",
        f"The plant step is {step_med / med:.1%} of the median cycle; the CANopen cycle takes "
        f"{med / np.median(ref_work):.1f}× the in-process `fmu:` link's. The difference is python-can's "
        "virtual bus, the two receive threads and canopen's dispatch (7 frames a cycle).",
        "",
        f"### Highest cycle rate over a whole dig ({dig_s:g} s, real time)",
        "",
        "The same dig in real time on the runner's absolute schedule at decreasing cycle times (the "
        "plant steps the same cycle time). An overrun is a cycle that ends after the next one is due; "
        "a missed cycle is one whose TPDOs did not arrive within the timeout (the runner goes on, "
        "three in a row end the run).",
        "",
        "| cycle (ms) | rate (Hz) | cycles | overruns | missed | lateness p99 (ms) | work p99 (ms) | outcome |",
        "|---|---|---|---|---|---|---|---|",
    ]
    held, ok_so_far = None, True
    for period in (0.010, 0.005, 0.002, 0.001):
        rec = _Collect()
        res, err = _dig(fmu_path, rig, period, dig_s, realtime=True, rec=rec)
        summary = res.timing_summary()
        out.append(f"| {period * 1e3:g} | {1 / period:g} | {res.cycles} | {res.overruns} | {rec.missed} | "
                   f"{_ms(summary['lateness_p99_s'])} | {_ms(summary['work_p99_s'])} | "
                   f"{res.outcome}{'' if err is None else f' (plant: {err})'} |")
        ok_so_far = ok_so_far and res.overruns == 0 and rec.missed == 0 and res.outcome == "finished"
        if ok_so_far:
            held = period
    load = os.getloadavg()[0]
    if held is not None:
        out += ["", f"Highest rate held for the whole dig in this run (it and every slower rate without an "
                f"overrun or a missed cycle): **{1 / held:g} Hz ({held * 1e3:g} ms cycle)**, "
                f"{PLC_CYCLE_S / held:g}× a PLC's 10 ms cycle. Load average at the end: {load:.1f} on "
                f"{os.cpu_count()} cores (the machine is shared; the as-fast-as-possible cycle above "
                "is the bound an idle machine approaches)."]
    else:
        out += ["", f"No rate held for the whole dig without an overrun in this run (load average {load:.1f} "
                f"on {os.cpu_count()} cores; the machine is shared)."]
    return "\n".join(out) + "\n"
