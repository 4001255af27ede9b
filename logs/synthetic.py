"""Synthetic runs: a smooth planned dig and a delayed, noisy "actual" response, recorded with
the real `Recorder`. Used by the tests and the recorder benchmark, and handy for trying a report
or a Foxglove layout without a rig:

    python -m logs.synthetic out/synthetic.mcap [--duration 13.2] [--delay-cycles 1]

The shapes only resemble a dig (bell-shaped hoist speed, a crowd push then retract); they are
not the planner's output.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from logs.recorder import Recorder
from planner.profile import SetpointProfile


def synthetic_profile(duration_s: float = 13.2, cycle_s: float = 0.01, fill_factor: float = 0.91) -> SetpointProfile:
    """A planned profile with the required columns plus energy, volume and fill factor."""
    t = np.arange(0.0, duration_s + cycle_s / 2, cycle_s)
    s = t / duration_s
    hoist_rpm = 1200.0 * np.sin(np.pi * s) ** 2
    crowd_rpm = 900.0 * np.sin(2 * np.pi * s) * np.sin(np.pi * s)
    hoist_N = 12000.0 + 15000.0 * np.sin(np.pi * s)
    crowd_N = 3000.0 + 6000.0 * np.sin(np.pi * s) * (1 - s)
    # Mechanical power from force and a drum speed proportional to motor speed.
    hoist_W = hoist_N * hoist_rpm * 2e-4
    crowd_W = np.abs(crowd_N * crowd_rpm) * 2e-4
    hoist_J = np.concatenate([[0.0], np.cumsum(0.5 * (hoist_W[1:] + hoist_W[:-1]) * np.diff(t))])
    crowd_J = np.concatenate([[0.0], np.cumsum(0.5 * (crowd_W[1:] + crowd_W[:-1]) * np.diff(t))])
    volume = 0.16 * fill_factor * (10 * s**3 - 15 * s**4 + 6 * s**5)
    cols = {
        "time_s": t,
        "hoist_setpoint_mA": 20.0 * hoist_rpm / 1460.0,
        "crowd_setpoint_mA": 20.0 * np.clip(crowd_rpm, 0, None) / 1430.0,
        "hoist_speed_rpm": hoist_rpm,
        "crowd_speed_rpm": crowd_rpm,
        "hoist_force_N": hoist_N,
        "crowd_force_N": crowd_N,
        "hoist_energy_J": hoist_J,
        "crowd_energy_J": crowd_J,
        "volume_m3": volume,
        "fill_factor": volume / 0.16,
    }
    meta = {"method": "synthetic", "V_m3": float(volume[-1]), "fill_factor": float(volume[-1] / 0.16), "t_f_s": duration_s, "J": 0.61}
    return SetpointProfile(cols, cycle_s, meta)


@dataclass(frozen=True)
class Response:
    """How the synthetic "actual" differs from the plan."""

    delay_cycles: int = 1  # a co-simulation answers one step late
    speed_gain: float = 1.0  # actual = gain * delayed plan + noise
    force_gain: float = 1.0
    speed_noise_rpm: float = 5.0
    force_noise_N: float = 200.0
    fill_factor_offset: float = 0.0
    energy_gain: float = 1.0
    lateness_s: float = 0.0002  # typical cycle lateness
    late_cycles: tuple[int, ...] = ()  # cycles that overran
    seed: int = 3


def actual_columns(profile: SetpointProfile, resp: Response) -> dict[str, np.ndarray]:
    """The actual response per plan sample (vectorised)."""
    rng = np.random.default_rng(resp.seed)
    n = len(profile)
    idx = np.clip(np.arange(n) - resp.delay_cycles, 0, n - 1)
    out = {}
    for name, gain, noise in (("hoist_speed_rpm", resp.speed_gain, resp.speed_noise_rpm),
                              ("crowd_speed_rpm", resp.speed_gain, resp.speed_noise_rpm),
                              ("hoist_force_N", resp.force_gain, resp.force_noise_N),
                              ("crowd_force_N", resp.force_gain, resp.force_noise_N)):
        out[name] = gain * profile[name][idx] + rng.normal(0.0, noise, n)
    out["fill_factor"] = profile["fill_factor"][idx] + resp.fill_factor_offset * np.linspace(0, 1, n)
    out["volume_m3"] = out["fill_factor"] * 0.16
    out["hoist_energy_J"] = resp.energy_gain * profile["hoist_energy_J"][idx]
    out["crowd_energy_J"] = resp.energy_gain * profile["crowd_energy_J"][idx]
    return out


def record_synthetic_run(
    path: str | Path,
    profile: SetpointProfile | None = None,
    response: Response | None = None,
    metadata: dict[str, str] | None = None,
    flush_interval_s: float = 1.0,
    realtime_factor: float = 0.0,
    events: tuple[tuple[float, str, str, str], ...] = (),
    progress_path: str | Path | None = None,
) -> Path:
    """Record a synthetic run. realtime_factor > 0 paces cycles at cycle_s * factor of wall
    time (the SIGKILL test needs flushes to happen mid-run); 0 runs as fast as possible.
    events: (t_s, level, kind, message). progress_path: a file that gets a line
    "messages_on_disk cycles_played" whenever more messages have reached the disk (so a test
    knows how much a kill must leave readable)."""
    profile = profile or synthetic_profile()
    resp = response or Response()
    act = actual_columns(profile, resp)
    t = profile.time_s
    n = len(profile)
    rng = np.random.default_rng(resp.seed + 1)
    lateness = np.abs(rng.normal(0.0, resp.lateness_s, n))
    overrun = np.zeros(n, dtype=bool)
    overrun[list(resp.late_cycles)] = True
    lateness[overrun] += profile.cycle_s
    meta = {"planner": "synthetic", "link": "synthetic:", "project_version": "0", **(metadata or {})}
    ev = sorted(events)
    start_ns = time.time_ns()
    with Recorder(path, meta, flush_interval_s=flush_interval_s) as rec:
        rec.attach("rig.toml", b"[comparison]\n", "application/toml")
        rec.plan(profile, start_ns)
        rec.event(start_ns, "start", "synthetic run", t_s=0.0)
        wall0 = time.monotonic()
        on_disk = rec.flushed_messages
        sp_h, sp_c = profile["hoist_setpoint_mA"].tolist(), profile["crowd_setpoint_mA"].tolist()
        a = {k: v.tolist() for k, v in act.items()}
        for i, t_s in enumerate(t.tolist()):
            ns = start_ns + round(t_s * 1e9)
            while ev and ev[0][0] <= t_s:
                et, level, kind, message = ev.pop(0)
                rec.event(ns, kind, message, level=level, t_s=et)
            rec.setpoint(ns, cycle=i, t_s=t_s, hoist_setpoint_mA=sp_h[i], crowd_setpoint_mA=sp_c[i], control_word=3, heartbeat=i & 0xFFFF)
            rec.feedback(
                ns, cycle=i, t_s=t_s, hoist_speed_rpm=a["hoist_speed_rpm"][i], crowd_speed_rpm=a["crowd_speed_rpm"][i],
                hoist_force_N=a["hoist_force_N"][i], crowd_force_N=a["crowd_force_N"][i], status_word=3, fault_code=0,
                heartbeat_echo=i & 0xFFFF, cycle_counter=i,
                extra={k: a[k][i] for k in ("fill_factor", "volume_m3", "hoist_energy_J", "crowd_energy_J")},
            )
            rec.timing(ns, cycle=i, scheduled_s=t_s, lateness_s=float(lateness[i]), write_rtt_s=2e-4, read_rtt_s=2e-4,
                       work_s=5e-4, overrun=bool(overrun[i]))
            if progress_path is not None and rec.flushed_messages != on_disk:
                on_disk = rec.flushed_messages
                with open(progress_path, "a") as f:
                    f.write(f"{on_disk} {i + 1}\n")
            if realtime_factor > 0:
                delay = wall0 + (i + 1) * profile.cycle_s * realtime_factor - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        rec.event(start_ns + round(t[-1] * 1e9), "finished", "synthetic run finished", t_s=float(t[-1]))
    return Path(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m logs.synthetic", description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--duration", type=float, default=13.2)
    ap.add_argument("--delay-cycles", type=int, default=1)
    ap.add_argument("--realtime-factor", type=float, default=0.0)
    ap.add_argument("--flush-interval", type=float, default=1.0)
    ap.add_argument("--progress", default=None)
    args = ap.parse_args(argv)
    record_synthetic_run(args.out, synthetic_profile(args.duration), Response(delay_cycles=args.delay_cycles),
                         flush_interval_s=args.flush_interval, realtime_factor=args.realtime_factor,
                         progress_path=args.progress)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
