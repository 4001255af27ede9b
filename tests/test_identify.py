"""Plant identification (`hil identify`): a run is recorded through the real runner and the `fmu:`
link (fast mode, as `hil run --fast`) against a plant whose parameters differ from the rig's and
are hidden from the fit; the fit starts from the default rig, must find them, and its rig
fragment must reproduce the recording when the run is repeated with `--rig`."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from hil.identify import IdentifyError, identifiable_keys, identify, load_replay, simulate
from hil.rig import load_rig
from hil.scenario import load_scenario
from hil.session import make_plan, run_session
from logs.reader import read_recording

HIL = [sys.executable, "-m", "hil"]
BW_H = "drives.hoist.speed_loop_bandwidth_rad_s"
BW_C = "drives.crowd.speed_loop_bandwidth_rad_s"
K1 = "material.K1_Pa"
# The machine: +35 % and -35 % on the two speed loops and +30 % on the cutting resistance
# against the rig, and sensor noise on both speeds and forces.
FACTORS = {BW_H: 1.35, BW_C: 0.65, K1: 1.30}
NOISE = {"sensor_noise_rpm": 1.0, "sensor_noise_N": 30.0}


def machine_values(rig=None) -> dict[str, float]:
    """rig key -> the machine's value."""
    from hil.identify import _get

    data = (rig or load_rig()).toml_dict()
    return {key: f * float(_get(data, key)) for key, f in FACTORS.items()}


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    scenario = replace(load_scenario(None), realtime=False)
    return scenario, make_plan(scenario, tmp_path_factory.mktemp("plan"))


def record(scenario, planned, out, fmu_path, parameters=None):
    """One recorded run through the runner and the fmu: link; `parameters` override the plant's
    FMU parameters behind the rig's back (the machine differs from its rig file)."""
    from fmu.plant import ShovelPlant

    def machine():
        return ShovelPlant(fmu_path, scenario.rig, surface=planned.surface, start_yz_m=planned.start_yz_m,
                           step_s=scenario.cycle_s, parameters=parameters)

    result = run_without_report(scenario, out, planned=planned, link_kwargs={"plant_factory": machine})
    assert result.run.outcome == "finished", result.run.message
    return result.recording


def run_without_report(scenario, out, **kwargs):
    """run_session as `hil run` does it, without the report's figures (the recording is what
    these tests need; the report costs more than the run)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("logs.report.write_report", lambda *args, **kwargs: {})
        return run_session(scenario, out, progress=False, **kwargs)


def nrmse_pct(a, b) -> dict[str, float]:
    """RMSE of b's speeds and forces against a's, % of a's peak (the recordings share their cycles)."""
    fa, fb = read_recording(a).feedback, read_recording(b).feedback
    out = {}
    for s in ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N"):
        n = min(len(fa[s]), len(fb[s]))
        out[s] = 100 * float(np.sqrt(np.mean((fa[s][:n] - fb[s][:n]) ** 2)) / np.max(np.abs(fa[s][:n])))
    return out


@pytest.fixture(scope="module")
def machine_run(planned, fmu_path, tmp_path_factory):
    scenario, plan = planned
    rig = scenario.rig
    names = identifiable_keys(rig)
    hidden = {names[key]: value for key, value in machine_values(rig).items()} | NOISE
    return record(scenario, plan, tmp_path_factory.mktemp("machine"), fmu_path, hidden)


def test_replay_of_a_recording_reproduces_it_exactly(planned, fmu_path, tmp_path):
    """The replay (setpoints through the codec and PLC logic, the safe start's status read and
    enable scan in front) feeds the plant exactly what the fmu: link fed it."""
    scenario, plan = planned
    rec = record(scenario, plan, tmp_path, fmu_path)
    replay = load_replay(rec)
    assert list(replay.pre_enable) == [False, True] and replay.cycles == read_recording(rec).count("/feedback")
    sim = simulate(replay, load_rig(), fmu_path=fmu_path, noise=True)
    for s, y in sim.items():
        assert np.array_equal(y, replay.measured[s]), s
    # ... and a plant that differs does not: the comparison can fail
    other = simulate(replay, load_rig(), {"K1_Pa": 1.3 * load_rig().material.K1_Pa}, fmu_path=fmu_path, noise=True)
    assert np.max(np.abs(other["hoist_force_N"] - replay.measured["hoist_force_N"])) > 500.0


def test_identifies_hidden_parameters_and_the_fragment_reproduces_the_run(planned, machine_run, fmu_path, tmp_path):
    scenario, plan = planned
    res = identify([machine_run], load_rig(), list(FACTORS), fmu_path=fmu_path, progress=False)
    machine = machine_values()
    for e in res.estimates:
        true = machine[e.key]
        assert abs(e.value / true - 1) < 0.10, (e.key, e.value, true)
        assert e.ci_low < e.value < e.ci_high and e.ci_rel < 0.10, (e.key, e.ci_low, e.ci_high)
        assert not e.warnings, e.warnings
    assert all(a.rmse < b.rmse for a, b in zip(res.after, res.before)), (res.before, res.after)

    fragment = tmp_path / "identified.toml"
    fragment.write_text(res.fragment())
    rig = load_rig(fragment)  # what `--rig` does
    assert rig.drives.hoist.speed_loop_bandwidth_rad_s == pytest.approx(res.values[BW_H], rel=1e-5)
    rerun = record(replace(scenario, rig=rig), plan, tmp_path / "rerun", fmu_path)
    err = nrmse_pct(machine_run, rerun)
    assert err["hoist_speed_rpm"] < 1.0 and err["crowd_speed_rpm"] < 1.0, err
    assert err["hoist_force_N"] < 2.0, err

    # The failing case: the rig the fit started from does not reproduce the machine's run. Stiff
    # speed loops track their references whatever their exact bandwidth, so the speeds alone
    # barely tell; the forces do.
    start = record(scenario, plan, tmp_path / "start", fmu_path)
    err_start = nrmse_pct(machine_run, start)
    assert err_start["hoist_force_N"] > 4.0, err_start
    assert err_start["hoist_force_N"] > 3 * err["hoist_force_N"], (err_start, err)
    assert err_start["crowd_speed_rpm"] > err["crowd_speed_rpm"], (err_start, err)


def test_a_parameter_the_run_does_not_inform_is_reported_not_identifiable(planned, fmu_path, tmp_path):
    """A run that never cuts says nothing about the cutting resistance: the fit reports K1 as
    not identifiable (no finite interval) instead of returning a confident number, and still
    finds the crowd loop from the same run."""
    from hil.session import Planned

    scenario, plan = planned
    free = Planned(plan.profile, start_yz_m=plan.start_yz_m)  # the same motion, no pile
    machine = machine_values(scenario.rig)
    names = identifiable_keys(scenario.rig)

    def machine_plant():
        from fmu.plant import ShovelPlant

        return ShovelPlant(fmu_path, scenario.rig, surface=None, start_yz_m=plan.start_yz_m, step_s=scenario.cycle_s,
                           parameters={names[BW_C]: machine[BW_C]} | NOISE)

    result = run_without_report(scenario, tmp_path, planned=free, link_kwargs={"plant_factory": machine_plant})
    assert result.run.outcome == "finished", result.run.message
    replay = replace(load_replay(result.recording), start_yz_m=plan.start_yz_m)  # no plan.json: give the pose
    assert replay.surface is None
    res = identify([replay], load_rig(), [K1, BW_C], fmu_path=fmu_path, progress=False)
    k1, bw = res.estimates
    assert not np.isfinite(k1.rel_sigma) and any("do not depend on it" in w for w in k1.warnings), k1
    assert abs(bw.value / machine[BW_C] - 1) < 0.10 and not bw.warnings, bw


def test_cli_prints_intervals_and_writes_a_fragment_rig_check_accepts(machine_run, realtime_machine_run, tmp_path):
    """Two recordings of the same machine, one lock-step and one real-time, fitted together."""
    out = tmp_path / "k1.toml"
    p = subprocess.run(HIL + ["identify", str(machine_run), str(realtime_machine_run[0]), "--params", "K1_Pa",
                              "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "2 recording(s)" in p.stdout and "alignment: setpoints replayed late by (cycles) run.mcap 0, run.mcap" in p.stdout
    assert "95 % confidence interval" in p.stdout and "material.K1_Pa" in p.stdout
    assert "before" in p.stdout and "after" in p.stdout and "s^2 (J^T J)^-1" in p.stdout
    text = out.read_text()
    assert "[material]\nK1_Pa = " in text
    k1 = load_rig(out).material.K1_Pa
    start, true = load_rig().material.K1_Pa, machine_values()[K1]
    assert abs(k1 - true) < 0.5 * abs(start - true)  # towards the machine's K1
    check = subprocess.run(HIL + ["rig", "check", str(out)], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stdout + check.stderr


def test_errors_name_the_file_and_the_valid_parameters(machine_run, tmp_path, fmu_path):
    text = tmp_path / "notes.txt"
    text.write_text("not a recording\n")
    with pytest.raises(IdentifyError, match=r"notes\.txt: not an MCAP file"):
        identify([text], load_rig(), fmu_path=fmu_path, progress=False)

    from logs.recorder import Recorder

    empty = tmp_path / "empty.mcap"
    with Recorder(empty, {"project": "shovel-hil"}) as rec:
        rec.event(1, "start", "nothing streamed")
    with pytest.raises(IdentifyError, match=r"empty\.mcap: no setpoints recorded"):
        identify([empty], load_rig(), fmu_path=fmu_path, progress=False)

    with pytest.raises(IdentifyError, match=r"unknown parameter 'hoist_mass'; identifiable: .*material\.K1_Pa"):
        identify([machine_run], load_rig(), ["hoist_mass"], fmu_path=fmu_path, progress=False)
    with pytest.raises(IdentifyError, match=r"run\.mcap: signal 'hoist_current_A' not recorded; recorded: .*"):
        identify([machine_run], load_rig(), signals=["hoist_current_A"], fmu_path=fmu_path, progress=False)

    p = subprocess.run(HIL + ["identify", str(text), "--out", str(tmp_path / "x.toml")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and "notes.txt" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "x.toml").exists()


@pytest.fixture(scope="module")
def realtime_machine_run(planned, tmp_path_factory):
    """A real-time run through the emulated PLC over Modbus TCP (its own process, its own scan
    clock) whose plant is the machine; the bench's rig is the default."""
    from hil.commands.demo import free_port, start_emulated_plc, stop_process

    scenario, plan = planned
    out = tmp_path_factory.mktemp("realtime")
    machine = machine_values(scenario.rig)
    (out / "machine.toml").write_text(
        f"[drives.hoist]\nspeed_loop_bandwidth_rad_s = {machine[BW_H]!r}\n"
        f"[drives.crowd]\nspeed_loop_bandwidth_rad_s = {machine[BW_C]!r}\n[material]\nK1_Pa = {machine[K1]!r}\n"
        f"[fmu]\nsensor_noise_rpm = {NOISE['sensor_noise_rpm']!r}\nsensor_noise_N = {NOISE['sensor_noise_N']!r}\n")
    for attempt in range(2):  # a real-time run on a shared 2-core machine may trip the PLC watchdog once
        port = free_port()
        proc, log_file = start_emulated_plc(out, out / "machine.toml", plan.surface, plan.start_yz_m, port)
        try:
            bench = replace(scenario, link=f"modbus-tcp://127.0.0.1:{port}", realtime=True, duration_s=6.0)
            result = run_without_report(bench, out / f"run{attempt}", planned=plan)
        finally:
            stop_process(proc)
            log_file.close()
        if result.run.outcome == "finished":
            break
    assert result.run.outcome == "finished", result.run.message
    return result.recording, out / "machine.toml"


def test_a_real_time_plc_run_is_replayed_on_the_plcs_scan_clock(realtime_machine_run, fmu_path):
    """The emulated PLC scans on its own clock: some bench cycles see no new scan, some two. The
    replay steps the plant once per PLC scan (its cycle counter) and so reproduces the run with
    the machine's parameters; one step per bench cycle does not do as well."""
    recording, machine_rig = realtime_machine_run
    replay = load_replay(recording)
    assert replay.scans.sum() > 0.8 * replay.cycles
    rig = load_rig(machine_rig)
    errors = min(({t.signal: t.nrmse_pct for t in _errors(replay, rig, fmu_path, d)} for d in range(3)),
                 key=lambda e: max(e.values()))
    best = max(errors.values())
    # what is left is the scans' timing within a cycle, which no recording holds (docs/identify.md)
    assert errors["hoist_speed_rpm"] < 1.0 and errors["crowd_speed_rpm"] < 1.0, errors
    assert best < 2.0, errors
    if abs(int(replay.scans.sum()) - replay.cycles) >= 5:  # the PLC fell behind the bench (a loaded machine)
        lockstep = replace(replay, scans=np.ones_like(replay.scans))
        naive = min(max(t.nrmse_pct for t in _errors(lockstep, rig, fmu_path, d)) for d in range(3))
        assert naive > best, (naive, best)


def test_plant_inputs_follow_the_scans_and_the_delay():
    """Cycle k's setpoint drives scans[k] plant steps (none, one or two), `delay` cycles late; each
    recorded sample reads the plant after the last scan before it."""
    from hil.identify import Replay

    r = Replay(path=None, rig=None, surface=None, start_yz_m=None, cycle_s=0.01,
               hoist_mA=np.array([5.0, 6.0, 7.0, 8.0]), crowd_mA=np.array([1.0, 2.0, 3.0, 4.0]),
               enable=np.array([True, True, True, False]), skip=2, scans=np.array([1, 0, 2, 1]), measured={},
               pre_enable=np.array([False, True]))
    h, c, en, index = r.plant_inputs()
    assert h.tolist() == [0, 0, 5, 7, 7, 8] and c.tolist() == [0, 0, 1, 3, 3, 4]
    assert en.tolist() == [False, True, True, True, True, False]
    assert index.tolist() == [2, 2, 4, 5]  # cycle 1 saw no new scan: it reads what cycle 0 read
    h, _, en, _ = r.plant_inputs(delay=1)
    assert h.tolist() == [0, 0, 0, 6, 6, 7] and en.tolist() == [False, True, True, True, True, True]


def _errors(replay, rig, fmu_path, delay):
    from hil.identify import tracking_errors

    return tracking_errors([replay], [simulate(replay, rig, fmu_path=fmu_path, delay=delay)], list(replay.measured))


def test_identifies_from_a_real_time_plc_run(realtime_machine_run, fmu_path):
    """The crowd loop and K1 from a real-time run (the hoist loop comes out a few % low from a
    6 s run: the scans' timing within a cycle is not recorded; docs/identify.md)."""
    recording, _ = realtime_machine_run
    res = identify([recording], load_rig(), [BW_C, K1], fmu_path=fmu_path, progress=False)
    machine = machine_values()
    for e in res.estimates:
        assert abs(e.value / machine[e.key] - 1) < 0.10, (e.key, e.value, machine[e.key])
    assert 0 <= res.delays[0] <= 3


def test_the_fragment_carries_what_the_starting_rig_changed(machine_run, fmu_path, tmp_path):
    """A bench's own rig (here a stricter comparison limit) plus the identified keys: the fragment
    alone, loaded with --rig, is that rig with the identified values."""
    bench = tmp_path / "bench.toml"
    bench.write_text("[comparison]\nspeed_rmse_pct_max = 7.5\n")
    res = identify([machine_run], load_rig(bench), [K1], fmu_path=fmu_path, progress=False, max_evaluations=8)
    fragment = tmp_path / "machine.toml"
    fragment.write_text(res.fragment())
    rig = load_rig(fragment)
    assert rig.comparison.speed_rmse_pct_max == 7.5
    assert rig.material.K1_Pa == pytest.approx(res.values[K1], rel=1e-5) and rig.material.K1_Pa != load_rig().material.K1_Pa
    assert "carried over from the starting rig" in fragment.read_text()
    default = load_rig().toml_dict()
    changed = {k for k in rig.toml_dict() if rig.toml_dict()[k] != default[k]}
    assert changed == {"comparison", "material"}
