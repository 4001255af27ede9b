"""Plant identification (`hil identify`): six parameters fitted to one 14 s recording.

The recording is made the way a bench makes one: the planned PTP dig of the sample pile through
the runner and the `fmu:` link (as fast as possible), against a plant whose parameters differ
from the rig's by 20-40 % and that adds sensor noise. The fit starts from the default rig."""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

# rig key -> the machine's value as a factor of the rig's (20-40 % off)
FACTORS = {
    "drives.hoist.speed_loop_bandwidth_rad_s": 1.30,
    "drives.crowd.speed_loop_bandwidth_rad_s": 0.70,
    "material.K1_Pa": 1.30,
    "material.psi": 0.73,
    "structure.m_0_kg": 0.80,
    "material.density_kg_m3": 1.31,
}
NOISE = {"sensor_noise_rpm": 1.0, "sensor_noise_N": 30.0}
TARGET_S = 30.0


# A second machine for the drive trains: inertias, loops and gear friction, at the rig's own
# sensor noise (only where the plant has friction).
DRIVE_FACTORS = {
    "drives.hoist.speed_loop_bandwidth_rad_s": 1.30,
    "drives.crowd.speed_loop_bandwidth_rad_s": 0.70,
    "drives.hoist.inertia_kgm2": 1.30,
    "drives.crowd.inertia_kgm2": 0.75,
    "drives.hoist.coulomb_friction_Nm": 1.40,
    "drives.crowd.coulomb_friction_Nm": 0.70,
}


def machine_values(rig, factors=None) -> dict[str, float]:
    from hil.identify import _get

    return {key: f * float(_get(rig.toml_dict(), key)) for key, f in (factors or FACTORS).items()}


def _record(out: Path, fmu_path: Path, factors=None, noise=None) -> Path:
    from fmu.plant import ShovelPlant
    from hil.identify import identifiable_keys
    from hil.scenario import load_scenario
    from hil.session import make_plan, run_session

    scenario = replace(load_scenario(None), realtime=False, duration_s=14.0)
    planned = make_plan(scenario, out / "plan")
    names = identifiable_keys(scenario.rig)
    params = {names[key]: value for key, value in machine_values(scenario.rig, factors).items()}
    params |= NOISE if noise is None else noise

    def machine():
        return ShovelPlant(fmu_path, scenario.rig, surface=planned.surface, start_yz_m=planned.start_yz_m,
                           step_s=scenario.cycle_s, parameters=params)

    result = run_session(scenario, out / "run", planned=planned, progress=False,
                         link_kwargs={"plant_factory": machine})
    if result.run.outcome != "finished":
        raise RuntimeError(f"recording failed: {result.run.message}")
    return result.recording


def run(quick: bool = False) -> str:
    from fmu.build import build_fmu
    from hil.identify import identifiable_keys, identify, load_replay
    from hil.rig import load_rig

    reps = 1 if quick else 3
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        fmu_path = build_fmu(Path(tmp) / "fmu")
        recording = _record(Path(tmp), fmu_path)
        replay = load_replay(recording)
        times, results = [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            res = identify([replay], load_rig(), list(FACTORS), fmu_path=fmu_path, progress=False)
            times.append(time.perf_counter() - t0)
            results.append(res)
        drive = None
        rig = load_rig()
        if all(k in identifiable_keys(rig) for k in DRIVE_FACTORS):
            drec = _record(Path(tmp) / "drive", fmu_path, DRIVE_FACTORS, noise={})
            t0 = time.perf_counter()
            dres = identify([drec], rig, list(DRIVE_FACTORS), fmu_path=fmu_path, progress=False)
            drive = (dres, time.perf_counter() - t0, rig)
    load_after = os.getloadavg()[0]
    res = results[times.index(statistics.median_low(times))]
    machine = machine_values(load_rig())
    median = statistics.median(times)
    per_run_ms = 1e3 * median / res.evaluations
    lines = [
        "## Plant identification (`hil identify`)",
        "",
        f"Six parameters fitted to one {replay.cycles * replay.cycle_s:.1f} s recording ({replay.cycles} cycles of "
        f"{replay.cycle_s * 1e3:g} ms; the PTP dig of the sample pile through the runner and the `fmu:` link) of a "
        "plant whose parameters differ from the rig's by 20-40 % and that adds sensor noise "
        f"({NOISE['sensor_noise_rpm']:g} rpm, {NOISE['sensor_noise_N']:g} N). The fit starts from the default rig; "
        "residuals on both speeds and both forces. "
        f"{reps} fit(s) ({', '.join(f'{t:.1f}' for t in times)} s); load average {load_before:.1f} before / "
        f"{load_after:.1f} after on 2 cores.",
        "",
        "| fit time (median) | plant runs | per run | target | |",
        "|---|---|---|---|---|",
        f"| {median:.1f} s | {res.evaluations} | {per_run_ms:.0f} ms | <= {TARGET_S:g} s | "
        f"{'met' if median <= TARGET_S else 'NOT met'} |",
        "",
        "| parameter | rig (start) | machine | identified | error | 95 % CI |",
        "|---|---|---|---|---|---|",
    ]
    for e in res.estimates:
        true = machine[e.key]
        lines.append(f"| `{e.key}` | {e.start:.4g} | {true:.4g} | {e.value:.4g} | {100 * (e.value / true - 1):+.2f} % | "
                     f"{e.ci_low:.4g} .. {e.ci_high:.4g} |")
    lines += ["", "| signal | RMSE before | after | % of peak before | after |", "|---|---|---|---|---|"]
    for b, a in zip(res.before, res.after):
        lines.append(f"| {b.signal} | {b.rmse:.4g} | {a.rmse:.4g} | {b.nrmse_pct:.2f} % | {a.nrmse_pct:.2f} % |")
    worst = max(abs(e.value / machine[e.key] - 1) for e in res.estimates)
    lines += ["", f"Largest parameter error {100 * worst:.2f} %; warnings: {'; '.join(res.warnings) or 'none'}. "
              f"The fit's own cost: {res.cost_start:.4g} -> {res.cost:.4g} ({res.message})."]
    if drive is not None:
        dres, dtime, rig = drive
        dmachine = machine_values(rig, DRIVE_FACTORS)
        lines += ["", "Drive trains (a second 14 s recording, a machine with other inertias, loops and gear "
                  f"friction, at the rig's own sensor noise: {rig.fmu.sensor_noise_rpm:g} rpm, "
                  f"{rig.fmu.sensor_noise_N:g} N; forces measured as `{rig.plant.force_measurement}`): "
                  f"{dtime:.1f} s, {dres.evaluations} plant runs.", "",
                  "| parameter | rig (start) | machine | identified | error | 95 % CI |", "|---|---|---|---|---|---|"]
        for e in dres.estimates:
            true = dmachine[e.key]
            lines.append(f"| `{e.key}` | {e.start:.4g} | {true:.4g} | {e.value:.4g} | "
                         f"{100 * (e.value / true - 1):+.2f} % | {e.ci_low:.4g} .. {e.ci_high:.4g} |")
        lines.append(f"\nWarnings: {'; '.join(dres.warnings) or 'none'}.")
    return "\n".join(lines) + "\n"
