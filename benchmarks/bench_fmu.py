"""The FMU plant's speed: a whole dig (14 s, 1 ms internal step, 10 ms communication step) through
`ShovelPlant` (batch `run()` and per-step `step()`), the cost of one step, the model alone (one
`fmi2DoStep` over the whole dig), and fmpy's own `simulate_fmu` on the same FMU and input. The
plant is the default rig's `machine` set (every effect on); the `ideal` set's `run()` is timed
beside it. CPU time (this process) is quoted beside wall time: on a shared machine the wall
time mostly measures the other processes."""

from __future__ import annotations

import os
import statistics
import tempfile
import time

import numpy as np

DIG_S = 14.0
STEP_S = 0.01


def _dig_setpoints():
    """A 14 s dig: trapezoidal hoist and crowd references (mA) like a planned profile's."""
    t = np.arange(int(round(DIG_S / STEP_S))) * STEP_S
    ramp = np.clip(np.minimum(t / 3.0, (DIG_S - t) / 3.0), 0.0, 1.0)
    return t, 7.0 * ramp, 5.5 * np.clip(ramp * 1.3 - 0.2, 0.0, 1.0)


def _surface():
    from planner.surface import Surface

    # a straight face from the default start pose, 1.2 m up per m forward (the teeth cut all along)
    return Surface(np.array([[0.05, 1.2], [0.0, 0.0]]), 0.0, 1.0, 2.3, 1.0)


def _pct(xs, q):
    return float(np.percentile(np.asarray(xs), q))


def run(quick: bool = False) -> str:
    from fmpy import simulate_fmu

    from fmu.build import build_fmu
    from fmu.plant import ShovelPlant
    from fmu.variables import INPUTS
    from hil.rig import load_rig

    reps = 5 if quick else 21
    load_before = os.getloadavg()[0]
    from hil.rig import parse_rig

    rig = load_rig()
    ideal = parse_rig('[plant]\nset = "ideal"\n')
    t, hoist, crowd = _dig_setpoints()
    n = len(t)
    with tempfile.TemporaryDirectory() as tmp:
        fmu_path = build_fmu(tmp)
        surf = _surface()

        batch, batch_cpu, ideal_cpu, loop, per_step, setup = [], [], [], [], [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            plant = ShovelPlant(fmu_path, rig, surface=surf, step_s=STEP_S)
            setup.append(time.perf_counter() - t0)
            with plant:
                t0, c0 = time.perf_counter(), time.process_time()
                out = plant.run(hoist, crowd)
                batch.append(time.perf_counter() - t0)
                batch_cpu.append(time.process_time() - c0)
            with ShovelPlant(fmu_path, ideal, surface=surf, step_s=STEP_S) as plant:
                c0 = time.process_time()
                plant.run(hoist, crowd)
                ideal_cpu.append(time.process_time() - c0)
        for _ in range(max(3, reps // 3)):
            with ShovelPlant(fmu_path, rig, surface=surf, step_s=STEP_S) as plant:
                steps = np.empty(n)
                t0 = time.perf_counter()
                for i in range(n):
                    s0 = time.perf_counter()
                    plant.set_inputs(hoist[i], crowd[i])
                    plant.step()
                    steps[i] = time.perf_counter() - s0
                loop.append(time.perf_counter() - t0)
                per_step.append(steps)
        per_step = np.concatenate(per_step)

        # the model alone: one fmi2DoStep across the whole dig at constant inputs
        model_only, model_cpu = [], []
        with ShovelPlant(fmu_path, rig, surface=surf, step_s=STEP_S) as plant:
            plant.set_inputs(6.0, 5.0)
            for k in range(max(3, reps // 3)):
                t0, c0 = time.perf_counter(), time.process_time()
                rc = plant._doStep(plant._c, k * DIG_S, DIG_S, 1)
                model_only.append(time.perf_counter() - t0)
                model_cpu.append(time.process_time() - c0)
                assert rc == 0

        # every input of the FMU (fmpy warns for each one missing): the disturbances at their start values
        signals = np.zeros(n, dtype=[("time", float)] + [(name, bool if kind == "Boolean" else float)
                                                         for name, kind, *_ in INPUTS])
        for name, _kind, _unit, start, _doc in INPUTS:
            signals[name] = start
        signals["time"], signals["hoist_setpoint_mA"], signals["crowd_setpoint_mA"] = t, hoist, crowd
        fmpy_times = []
        for _ in range(max(3, reps // 3)):
            t0 = time.perf_counter()
            simulate_fmu(str(fmu_path), stop_time=DIG_S - STEP_S, step_size=STEP_S, output_interval=STEP_S,
                         input=signals, output=["hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N"])
            fmpy_times.append(time.perf_counter() - t0)

    med_batch, med_loop, med_fmpy = statistics.median(batch), statistics.median(loop), statistics.median(fmpy_times)
    med_model = statistics.median(model_only)
    lines = [
        "## FMU plant (ShovelDrive.fmu)",
        "",
        f"A {DIG_S:.0f} s dig ({n} communication steps of {STEP_S * 1e3:.0f} ms, 1 ms internal step, pile contact "
        f"all along), the `machine` plant set with every effect on, {reps} repetitions; target: ≥ 1000× real time "
        f"for `run()` (a dig in under 14 ms). Load average "
        f"{load_before:.1f} before / {os.getloadavg()[0]:.1f} after the run on {os.cpu_count()} cores.",
        "",
        "| what | median | p99 | real-time factor |",
        "|---|---|---|---|",
        f"| `ShovelPlant.run()` whole dig (batch fast path) | {med_batch * 1e3:.1f} ms | {_pct(batch, 99) * 1e3:.1f} ms | "
        f"{DIG_S / med_batch:.0f}× |",
        f"| `set_inputs()` + `step()` loop, whole dig | {med_loop * 1e3:.1f} ms | {_pct(loop, 99) * 1e3:.1f} ms | "
        f"{DIG_S / med_loop:.0f}× |",
        f"| `ShovelPlant.run()`, CPU time of this process | {statistics.median(batch_cpu) * 1e3:.1f} ms | "
        f"{_pct(batch_cpu, 99) * 1e3:.1f} ms | {DIG_S / statistics.median(batch_cpu):.0f}× |",
        f"| `ShovelPlant.run()`, `ideal` set, CPU time | {statistics.median(ideal_cpu) * 1e3:.1f} ms | "
        f"{_pct(ideal_cpu, 99) * 1e3:.1f} ms | {DIG_S / statistics.median(ideal_cpu):.0f}× |",
        f"| one `set_inputs()` + `step()` | {np.median(per_step) * 1e6:.1f} µs | {_pct(per_step, 99) * 1e6:.1f} µs | |",
        f"| model alone: one `fmi2DoStep` over {DIG_S:.0f} s (14 000 internal steps) | {med_model * 1e3:.2f} ms | "
        f"{_pct(model_only, 99) * 1e3:.2f} ms | {DIG_S / med_model:.0f}× |",
        f"| model alone, CPU time | {statistics.median(model_cpu) * 1e3:.2f} ms | {_pct(model_cpu, 99) * 1e3:.2f} ms | "
        f"{DIG_S / statistics.median(model_cpu):.0f}× |",
        f"| fmpy `simulate_fmu`, same FMU and input | {med_fmpy * 1e3:.0f} ms | {_pct(fmpy_times, 99) * 1e3:.0f} ms | "
        f"{DIG_S / med_fmpy:.0f}× |",
        f"| plant setup (extract, instantiate, parameters, init) | {statistics.median(setup) * 1e3:.1f} ms | "
        f"{_pct(setup, 99) * 1e3:.1f} ms | |",
        "",
        f"Ratios in this run: `run()` is {med_fmpy / med_batch:.0f}× faster than `simulate_fmu`, the step loop "
        f"{med_fmpy / med_loop:.0f}×; the model itself takes {100 * med_model / med_batch:.0f} % of a `run()` dig "
        f"(the rest is Python and ctypes per step). Final state of the batch run: teeth at "
        f"({out['teeth_y_m'][-1]:.2f}, {out['teeth_z_m'][-1]:.2f}) m, V = {out['volume_m3'][-1]:.3f} m³.",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover
    print(run(quick=True))
