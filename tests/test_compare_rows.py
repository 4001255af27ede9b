"""What a bench engineer reads in a comparison: every row's name, unit, limit and note, the run's
notes, and the figures of the fallbacks (energy, volume, fill factor, cycle time, several runs),
on small in-memory recordings whose answers are known; and the same rows, to the last figure, when
the recording's columns are spilled to disk and read in small blocks.

No FMU and no recording file: these tests guard `logs/compare.py` under mutation testing."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from logs import columns
from logs.compare import (
    RunComparison,
    actual_volume_m3,
    compare_run,
    cycle_s,
    energies_J,
    fill_factors,
    summarise_runs,
)
from logs.limits import Comparison
from logs.reader import Damage, Recording

LIMITS = Comparison(speed_rmse_pct_max=5.0, force_rmse_pct_max=8.0, speed_lag_s_max=0.3, fill_factor_error_max=0.05,
                    timing_p99_lateness_s_max=0.004, overruns_pct_max=0.5, energy_error_pct_max=10.0, error_events_max=0)
T = np.arange(0.0, 1.2, 0.01)  # 120 cycles of 10 ms
N = len(T)


def shape(t):
    return 1200 * np.sin(np.pi * t / 1.2) ** 2 + 50 * np.sin(7 * t)


def rec(plan=None, feedback=None, timing=None, events=None, metadata=None, plan_meta=None, attachments=None,
        truncated=False, cut_reason="", damage=()) -> Recording:
    topics = {"/plan": dict(plan or {}), "/feedback": dict(feedback or {}), "/timing": dict(timing or {})}
    if events:
        topics["/events"] = {k: np.array([e[i] for e in events], dtype=object)
                             for i, k in enumerate(("level", "kind", "message"))}
    return Recording(Path("mem.mcap"), dict(metadata or {}), dict(attachments or {}), topics, truncated, 7,
                     {"plan": dict(plan_meta or {})}, cut_reason=cut_reason, damage=list(damage))


def spill_recording(r: Recording, spill: columns.SpillDir) -> Recording:
    """The recording with every numeric column of /plan, /feedback and /timing on disk."""
    topics = dict(r.topics)
    for name in ("/plan", "/feedback", "/timing"):
        out = {}
        for key, values in r.topics.get(name, {}).items():
            col = spill.column(key)
            col.extend(np.asarray(values, dtype=float))
            out[key] = col
        topics[name] = out
    return dataclasses.replace(r, topics=topics, spill=spill)


@pytest.fixture
def small_blocks(monkeypatch, block_spill):
    monkeypatch.setattr(columns, "SELECT_MAX", 20)
    return block_spill


def full_run(**kw) -> Recording:
    """A run with every kind of data: the four signals (hoist speed 2 cycles late), fill factor,
    energies (load side, shaft, electrical), volume, timing, events."""
    plan = {"t_s": T, "hoist_speed_rpm": shape(T), "crowd_speed_rpm": -shape(T) / 2, "hoist_force_N": 1000 + shape(T),
            "crowd_force_N": 500 + shape(T) / 3, "fill_factor": T / 1.2 * 0.9, "hoist_energy_J": 100 * T,
            "crowd_energy_J": 10 * T}
    fb = {"t_s": T, "hoist_speed_rpm": np.interp(T - 0.02, T, shape(T)), "crowd_speed_rpm": -shape(T) / 2 * 1.02,
          "hoist_force_N": 1003 + shape(T), "crowd_force_N": 500 + shape(T) / 3, "extra.fill_factor": T / 1.2 * 0.88,
          "extra.hoist_energy_J": 110 * T, "extra.crowd_energy_J": 10 * T, "extra.volume_m3": T / 1.2 * 0.15,
          "extra.hoist_shaft_energy_J": 130 * T, "extra.crowd_shaft_energy_J": 12 * T,
          "extra.hoist_electrical_energy_J": 150 * T, "extra.crowd_electrical_energy_J": 15 * T}
    timing = {"lateness_s": np.arange(N) * 1e-5, "write_rtt_s": np.arange(N) * 1e-6, "read_rtt_s": np.full(N, 3e-4),
              "overrun": np.arange(N) % 40 == 0}
    events = [("error", "watchdog", "PLC watchdog"), ("warning", "w", "x"), ("error", "fault", "inverter 7")]
    return rec(plan, fb, timing, events, {"cycle_s": "0.01"}, **kw)


SHAFT = "∫T·ω dt at the motor shafts (load side + gear losses + the motors' kinetic energy)"
ELECTRICAL = "motor electrical input (shaft + copper and iron losses); Table 5's E_per is likely this"
COMPLETE = "1 = the recording ends with its summary and footer, every CRC holds"
PCT = "RMSE in % of the planned peak"
FULL_ROWS = [  # name, unit, limit, note
    ("hoist_speed.rmse", "rpm", None, "120 samples"),
    ("hoist_speed.rmse_pct", "%", 5.0, PCT),
    ("hoist_speed.max_error", "rpm", None, ""),
    ("hoist_speed.lag_s", "s", 0.3, "2.00 cycles of 10 ms"),
    ("hoist_speed.r2", "", None, ""),
    ("crowd_speed.rmse", "rpm", None, "120 samples"),
    ("crowd_speed.rmse_pct", "%", 5.0, PCT),
    ("crowd_speed.max_error", "rpm", None, ""),
    ("crowd_speed.lag_s", "s", 0.3, "0.00 cycles of 10 ms"),
    ("crowd_speed.r2", "", None, ""),
    ("hoist_force.rmse", "N", None, "120 samples"),
    ("hoist_force.rmse_pct", "%", 8.0, PCT),
    ("hoist_force.max_error", "N", None, ""),
    ("hoist_force.lag_s", "s", None, "0.00 cycles of 10 ms"),
    ("hoist_force.r2", "", None, ""),
    ("crowd_force.rmse", "N", None, "120 samples"),
    ("crowd_force.rmse_pct", "%", 8.0, PCT),
    ("crowd_force.max_error", "N", None, ""),
    ("crowd_force.lag_s", "s", None, "0.00 cycles of 10 ms"),
    ("crowd_force.r2", "", None, ""),
    ("fill_factor.planned", "", None, ""),
    ("fill_factor.actual", "", None, ""),
    ("fill_factor.error", "", 0.05, ""),
    ("energy.planned_J", "J", None, "load side, Eq. 15-16"),
    ("energy.actual_J", "J", None, "load side ∫F·v dt, Eq. 15-16"),
    ("energy.error_pct", "%", 10.0, "load side against load side"),
    ("energy.per_volume_kWh_m3", "kWh/m3", None, "J3, Eq. 14, actual"),
    ("energy.motor_shaft_J", "J", None, SHAFT),
    ("energy.electrical_J", "J", None, ELECTRICAL),
    ("energy.electrical_per_volume_kWh_m3", "kWh/m3", None, "E_per of Table 5 if it is electrical"),
    ("timing.lateness_p50_s", "s", None, ""),
    ("timing.lateness_p99_s", "s", 0.004, ""),
    ("timing.lateness_max_s", "s", None, ""),
    ("timing.write_rtt_p99_s", "s", None, ""),
    ("timing.read_rtt_p99_s", "s", None, ""),
    ("timing.overruns_pct", "%", 0.5, "3 of 120 cycles"),
    ("events.errors", "events", 0.0, "fault, watchdog"),
    ("recording.complete", "", 1.0, COMPLETE),
]


def rows(comp: RunComparison):
    return [(m.name, m.unit, m.limit, m.note) for m in comp.metrics]


def test_every_row_of_a_full_run_with_its_unit_limit_and_note():
    comp = compare_run(full_run(), LIMITS)
    assert rows(comp) == FULL_ROWS
    v = {m.name: m.value for m in comp.metrics}
    assert v["hoist_speed.lag_s"] == pytest.approx(0.02, abs=1e-4)
    assert v["hoist_force.rmse"] == pytest.approx(3.0) and v["hoist_force.max_error"] == pytest.approx(3.0)
    assert v["hoist_force.rmse_pct"] == pytest.approx(100 * 3.0 / float(np.max(1000 + shape(T))))
    assert v["crowd_force.r2"] == 1.0 and 0.98 < v["hoist_speed.r2"] < 1.0
    ff_p, ff_a = 1.19 / 1.2 * 0.9, 1.19 / 1.2 * 0.88
    assert (v["fill_factor.planned"], v["fill_factor.actual"]) == (pytest.approx(ff_p), pytest.approx(ff_a))
    assert v["fill_factor.error"] == pytest.approx(ff_p - ff_a)
    assert (v["energy.planned_J"], v["energy.actual_J"]) == (pytest.approx(110 * 1.19), pytest.approx(120 * 1.19))
    vol = 1.19 / 1.2 * 0.15
    assert v["energy.per_volume_kWh_m3"] == pytest.approx(120 * 1.19 / 3.6e6 / vol)
    assert v["energy.electrical_J"] == pytest.approx(165 * 1.19) and v["energy.motor_shaft_J"] == pytest.approx(142 * 1.19)
    assert v["energy.electrical_per_volume_kWh_m3"] == pytest.approx(165 * 1.19 / 3.6e6 / vol)
    assert v["timing.lateness_p50_s"] == pytest.approx(59.5e-5) and v["timing.lateness_p99_s"] == pytest.approx(0.99 * 119e-5)
    assert v["timing.lateness_max_s"] == pytest.approx(119e-5)
    assert v["timing.write_rtt_p99_s"] == pytest.approx(0.99 * 119e-6) and v["timing.read_rtt_p99_s"] == pytest.approx(3e-4)
    assert v["timing.overruns_pct"] == pytest.approx(2.5) and v["events.errors"] == 2.0
    assert [m.name for m in comp.failures] == ["timing.overruns_pct", "events.errors"] and not comp.passed
    assert comp.notes == [] and comp.truncated is False


def test_the_default_lag_window_is_two_seconds_and_can_be_widened():
    t = np.arange(0.0, 12.0, 0.1)
    y = 1200 * np.sin(np.pi * t / 12) ** 2 + 50 * np.sin(7 * t)
    r = rec({"t_s": t, "hoist_speed_rpm": y}, {"t_s": t, "hoist_speed_rpm": np.interp(t - 2.5, t, y)})
    lag = compare_run(r, LIMITS)["hoist_speed.lag_s"]
    assert lag.value is None and lag.note.startswith("no correlation peak within ±2 s ")
    lag = compare_run(r, LIMITS, max_lag_s=3.0)["hoist_speed.lag_s"]
    assert lag.value == pytest.approx(2.5, abs=0.005) and lag.note == "25.00 cycles of 100 ms" and lag.passed is False


def test_rows_of_what_a_recording_lacks_say_what_is_missing():
    plan = {"t_s": T, "hoist_speed_rpm": shape(T), "crowd_speed_rpm": shape(T), "hoist_force_N": shape(T)}
    fb = {"t_s": T, "hoist_speed_rpm": np.full(N, np.nan), "crowd_speed_rpm": np.full(N, 7.0)}
    comp = compare_run(rec(plan, fb, metadata={"cycle_s": "0.01"}), LIMITS)
    peak = "no correlation peak within ±0.3 s (the signal barely moves or is a straight line, or the delay is beyond the window)"
    assert rows(comp) == [
        ("hoist_speed.rmse", "rpm", None, "0 samples"),  # recorded, but never a finite value
        ("hoist_speed.rmse_pct", "%", 5.0, PCT),
        ("hoist_speed.max_error", "rpm", None, "not in the recording"),
        ("hoist_speed.lag_s", "s", 0.3, "not in the recording"),
        ("hoist_speed.r2", "", None, "not in the recording"),
        ("crowd_speed.rmse", "rpm", None, "120 samples"),
        ("crowd_speed.rmse_pct", "%", 5.0, PCT),
        ("crowd_speed.max_error", "rpm", None, ""),
        ("crowd_speed.lag_s", "s", 0.3, peak),  # a quarter of the 1.2 s run
        ("crowd_speed.r2", "", None, "not in the recording"),
        ("hoist_force.rmse_pct", "%", 8.0, "no hoist_force_N in the feedback"),
        ("crowd_force.rmse_pct", "%", 8.0, "no crowd_force_N in the plan"),
        ("fill_factor.planned", "", None, "not in the recording"),
        ("fill_factor.actual", "", None, "not in the recording"),
        ("fill_factor.error", "", 0.05, "fill factor (or volume and V_n) missing from plan or feedback"),
        ("energy.planned_J", "J", None, "load side, Eq. 15-16"),
        ("energy.actual_J", "J", None, "load side ∫F·v dt, Eq. 15-16"),
        ("energy.error_pct", "%", 10.0, "hoist/crowd energy missing from plan or feedback"),
        ("timing.lateness_p99_s", "s", 0.004, "no /timing messages"),
        ("timing.overruns_pct", "%", 0.5, "no /timing messages"),
        ("events.errors", "events", 0.0, ""),
        ("recording.complete", "", 1.0, COMPLETE),
    ]
    # the one figure it has fails; nothing it lacks passes or fails
    assert [m.name for m in comp.failures] == ["crowd_speed.rmse_pct"]
    assert all(m.passed is None for m in comp.metrics if m.name not in ("recording.complete", "crowd_speed.rmse_pct", "events.errors"))
    speeds = compare_run(rec({"t_s": T}, {"t_s": T, "crowd_speed_rpm": T}), LIMITS)
    assert rows(speeds)[:4] == [("hoist_speed.rmse_pct", "%", 5.0, "no hoist_speed_rpm in the plan"),
                                ("hoist_speed.lag_s", "s", 0.3, "no hoist_speed_rpm in the plan"),
                                ("crowd_speed.rmse_pct", "%", 5.0, "no crowd_speed_rpm in the plan"),
                                ("crowd_speed.lag_s", "s", 0.3, "no crowd_speed_rpm in the plan")]
    speeds = compare_run(rec({"t_s": T, "crowd_speed_rpm": T}, {"t_s": T}), LIMITS)
    assert rows(speeds)[2:4] == [("crowd_speed.rmse_pct", "%", 5.0, "no crowd_speed_rpm in the feedback"),
                                 ("crowd_speed.lag_s", "s", 0.3, "no crowd_speed_rpm in the feedback")]


def test_a_speed_lag_is_limited_in_magnitude_an_actual_ahead_of_its_plan_fails_too():
    t = np.arange(0.0, 6.0, 0.01)
    y = 1200 * np.sin(np.pi * t / 6) ** 2 + 50 * np.sin(7 * t)
    r = rec({"t_s": t, "hoist_speed_rpm": y, "hoist_force_N": y}, {"t_s": t, "hoist_speed_rpm": np.interp(t + 0.4, t, y),
                                                                  "hoist_force_N": np.interp(t + 0.4, t, y)})
    comp = compare_run(r, LIMITS)
    assert comp["hoist_speed.lag_s"].value == pytest.approx(-0.4, abs=1e-3) and comp["hoist_speed.lag_s"].passed is False
    assert comp["hoist_force.lag_s"].value == pytest.approx(-0.4, abs=1e-3) and comp["hoist_force.lag_s"].passed is None


def test_a_fill_factor_error_needs_both_fill_factors():
    for r in (rec({"t_s": T}, {"t_s": T}, plan_meta={"fill_factor": "0.9"}),
              rec({"t_s": T}, {"t_s": T, "extra.fill_factor": T})):
        comp = compare_run(r, LIMITS)
        assert comp["fill_factor.error"].passed is None
        assert comp["fill_factor.error"].note == "fill factor (or volume and V_n) missing from plan or feedback"


def test_a_clock_that_stands_still_gives_lags_in_seconds_only():
    """Feedback whose time stamps mostly repeat (a clock that stood still before the plan began)
    has no cycle time: a lag is given without cycles, and a lag not found names the window
    lag_s searched (max_lag_s), not a window of zero."""
    t = np.concatenate([np.full(70, -1.0), T[:60]])
    y = shape(T[:60])
    hoist = np.concatenate([np.zeros(70), np.interp(T[:60] - 0.02, T[:60], y)])
    r = rec({"t_s": T[:60], "hoist_speed_rpm": y, "crowd_speed_rpm": y},
            {"t_s": t, "hoist_speed_rpm": hoist, "crowd_speed_rpm": np.full(130, 3.0)})
    assert cycle_s(r) is None
    comp = compare_run(r, LIMITS, max_lag_s=0.25)
    assert comp["hoist_speed.lag_s"].value == pytest.approx(0.02, abs=1e-3) and comp["hoist_speed.lag_s"].note == ""
    assert comp["crowd_speed.lag_s"].note.startswith("no correlation peak within ±0.25 s ")


def test_a_run_that_was_cut_off_or_damaged_says_why_and_fails_complete():
    cut = compare_run(rec(truncated=True, cut_reason="no footer (crash?)"), LIMITS)
    assert cut["recording.complete"].note == "no footer (crash?)" and cut["recording.complete"].passed is False
    assert cut["recording.complete"].unit == "" and cut.truncated is True
    assert cut.notes[0].startswith("mem.mcap: CUT OFF") and "no footer (crash?)" in cut.notes[0]
    assert cut.notes[1] == "no /feedback messages: nothing to compare"
    damage = [Damage(100, 200, "chunk CRC mismatch")]
    both = compare_run(rec({"t_s": T}, {"t_s": T}, truncated=True, cut_reason="cut", damage=damage), LIMITS)
    note = both["recording.complete"].note
    assert note.startswith("cut; DAMAGED — 1 part(s)") and "bytes 100..200: chunk CRC mismatch" in note
    assert both.notes == [both.notes[0]] and "DAMAGED" in both.notes[0]
    damaged = compare_run(rec({"t_s": T}, {"t_s": T}, damage=damage), LIMITS)
    assert damaged["recording.complete"].note.startswith("DAMAGED") and damaged.truncated is False
    assert len(damaged.notes) == 1 and damaged.notes[0].startswith("mem.mcap: DAMAGED — 1 part(s)")
    d = damaged.to_dict()
    assert d["truncated"] is False and d["notes"] == damaged.notes
    with pytest.raises(KeyError, match="no.such"):
        damaged["no.such"]


def test_spilled_columns_give_every_row_of_the_arrays(small_blocks):
    def check(r):
        want = compare_run(r, LIMITS)
        got = compare_run(spill_recording(r, small_blocks), LIMITS)
        assert rows(got) == rows(want)
        for a, b in zip(want.metrics, got.metrics):
            assert a.passed == b.passed, a.name
            assert (a.value is None) == (b.value is None), a.name
            if a.value is not None:
                assert b.value == pytest.approx(a.value, rel=1e-9, abs=1e-12), a.name
        assert got.notes == want.notes and got.passed == want.passed
        return want

    check(full_run())
    # the energies from forces and speeds (Eq. 15-16), a plan longer than the feedback, and
    # motor-shaft energy from the power outputs
    plan, fb = forces_and_speeds()
    fb = {k: v[:80] for k, v in fb.items()}
    fb["extra.hoist_power_W"], fb["extra.crowd_power_W"] = 30 + 0 * fb["t_s"], 20 * fb["t_s"]
    assert check(rec(plan, fb)).get("energy.motor_shaft_J") is not None
    # the energy from the motor speeds and the rig's drives
    check(motor_speed_run())
    # volume from the fill factor, fill factor from the volume
    check(rec({"t_s": T, "volume_m3": 0.1 * T}, {"t_s": T[:50], "extra.volume_m3": 0.09 * T[:50]},
              metadata={"V_n_m3": "0.2"}))
    r = rec({"t_s": T, "fill_factor": T}, {"t_s": T, "extra.fill_factor": T, "extra.hoist_energy_J": T,
                                            "extra.crowd_energy_J": T}, metadata={"V_n_m3": "0.5"})
    assert check(r)["energy.per_volume_kWh_m3"].value == pytest.approx(2 * 1.19 / 3.6e6 / (1.19 * 0.5))
    # a feedback clock with a lost sample (NaN) still has its cycle
    t = T.copy()
    t[5] = np.nan
    assert check(rec({"t_s": T, "hoist_speed_rpm": shape(T)}, {"t_s": t, "hoist_speed_rpm": shape(T)}))[
        "hoist_speed.lag_s"].note == "0.00 cycles of 10 ms"


def test_runs_side_by_side_from_spilled_columns(small_blocks, monkeypatch):
    runs = [full_run(), rec(*forces_and_speeds()), motor_speed_run()]
    want = summarise_runs(runs)
    spilled_runs = [spill_recording(r, small_blocks) for r in runs]
    made, discarded = [], []
    column, discard = columns.SpillDir.column, columns.SpillColumn.discard

    def made_column(self, name):
        made.append(column(self, name))
        return made[-1]

    def discard_column(self):
        discarded.append(self)
        discard(self)

    monkeypatch.setattr(columns.SpillDir, "column", made_column)
    monkeypatch.setattr(columns.SpillColumn, "discard", discard_column)
    got = summarise_runs(spilled_runs)
    for w, g in zip(want, got):
        assert g.rmse_vs_reference.keys() == w.rmse_vs_reference.keys()
        for k in w.rmse_vs_reference:
            assert g.rmse_vs_reference[k] == pytest.approx(w.rmse_vs_reference[k], rel=1e-9)
        assert (g.V_m3, g.fill_factor, g.t_f_s, g.J_actual) == (w.V_m3, w.fill_factor, w.t_f_s, w.J_actual)
    # every column the alignment made on disk is freed once its RMSE is taken
    assert made and all(any(c is d for d in discarded) for c in made)
    # per signal compared: the plan's finite samples (t, value) and the aligned t, planned, actual
    assert len(made) == 5 * sum(len(s.rmse_vs_reference) for s in got)


# -- fallbacks ------------------------------------------------------------------------------------
def forces_and_speeds():
    plan = {"t_s": T, "hoist_force_N": 1000.0 + 500 * T * T, "rope_speed_m_s": 0.2 + 0 * T,
            "crowd_force_N": -500.0 + 0 * T, "handle_speed_m_s": 0.1 + T}
    fb = {"t_s": T, "hoist_force_N": 1100.0 + 500 * T * T, "crowd_force_N": -500.0 + 0 * T,
          "extra.rope_speed_m_s": 0.2 + 0 * T, "extra.handle_speed_m_s": 0.1 + T}
    return plan, fb


RIG = b"[drives.hoist]\nradius_m = 0.5\ngear_ratio = 10.0\n[drives.crowd]\nradius_m = 0.1\ngear_ratio = 5.0\n"


def motor_speed_run(**kw):
    rpm = 60 / (2 * math.pi)  # 1 rad/s at the motor
    plan, _ = forces_and_speeds()
    fb = {"t_s": T, "hoist_force_N": 1000.0 + 0 * T, "crowd_force_N": 200.0 + 0 * T,
          "hoist_speed_rpm": 4 * rpm + 0 * T, "crowd_speed_rpm": 10 * rpm * T}
    return rec(plan, fb, attachments=kw.pop("attachments", {"rig.toml": RIG}), **kw)


def trapezoid(y, t):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def test_energy_by_eq_15_16_up_to_the_end_of_the_feedback():
    plan, fb = forces_and_speeds()
    e_p, e_a = energies_J(rec(plan, fb))
    power_p = (1000.0 + 500 * T * T) * 0.2 - 500 * (0.1 + T)
    assert e_p == pytest.approx(trapezoid(power_p, T)) and e_a == pytest.approx(trapezoid(power_p + 100 * 0.2, T))
    # the plan read at the feedback's end, between two of its samples
    short = {k: v[:40] for k, v in fb.items()}
    short["t_s"] = T[:40] + 0.005
    e_p, _ = energies_J(rec(plan, short))
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (power_p[1:] + power_p[:-1]) * np.diff(T))])
    assert e_p == pytest.approx(float(np.interp(0.395, T, cum)))
    # ... before the plan's second sample: the share of its first interval
    first = {k: v[:2] for k, v in fb.items()}
    first["t_s"] = np.array([0.0, 0.004])
    assert energies_J(rec(plan, first))[0] == pytest.approx(0.4 * 0.5 * (power_p[0] + power_p[1]) * 0.01)
    # two samples are enough for ∫; non-finite samples are skipped
    two = {k: v[:2] for k, v in fb.items()}
    assert energies_J(rec(plan, two))[1] == pytest.approx(trapezoid(power_p[:2] + 20, T[:2]))
    gap = dict(fb)
    gap["hoist_force_N"] = fb["hoist_force_N"].copy()
    gap["hoist_force_N"][60] = np.nan
    keep = np.arange(N) != 60
    assert energies_J(rec(plan, gap))[1] == pytest.approx(trapezoid((power_p + 20)[keep], T[keep]))
    # the plan's cumulative columns only when it has both
    only_h = {**plan, "hoist_energy_J": 1e6 * T}
    assert energies_J(rec(only_h, fb))[0] == pytest.approx(trapezoid(power_p, T))
    # a plan with fewer than two finite samples has no energy
    flat = {k: np.where(T < 0.005, v, np.nan) for k, v in plan.items()}
    assert energies_J(rec(flat, fb)) == (None, pytest.approx(trapezoid(power_p + 20, T)))


def test_cumulative_energies_of_the_feedback_end_where_the_first_of_them_ends():
    plan = {"t_s": T, "hoist_energy_J": 100 * T, "crowd_energy_J": 10 * T}
    h = np.where(T <= 0.6, 0.3 * T, np.nan)  # small energies: a time and an energy must not mix
    c = np.where(T <= 0.9, 0.2 * T, np.nan)
    e_p, e_a = energies_J(rec(plan, {"t_s": T, "extra.hoist_energy_J": h, "extra.crowd_energy_J": c}))
    assert e_p == pytest.approx(110 * 0.6) and e_a == pytest.approx(0.3 * 0.6 + 0.2 * 0.9)
    h2 = np.where(T <= 0.9, 0.3 * T, np.nan)
    c2 = np.where(T <= 0.6, 0.2 * T, np.nan)
    assert energies_J(rec(plan, {"t_s": T, "extra.hoist_energy_J": h2, "extra.crowd_energy_J": c2}))[0] == \
        pytest.approx(110 * 0.6)
    # only the hoist's cumulative energy: the forces and speeds are used instead
    p2, fb = forces_and_speeds()
    _, e_a = energies_J(rec(p2, {**fb, "extra.hoist_energy_J": 5 * T}))
    assert e_a == pytest.approx(energies_J(rec(p2, fb))[1])


def test_energy_from_motor_speeds_needs_a_clock_both_speeds_and_the_rigs_drives():
    _, e_a = energies_J(motor_speed_run())
    want = trapezoid(1000 * 4 * 0.5 / 10 + 200 * 10 * T * 0.1 / 5, T)
    assert e_a == pytest.approx(want)
    assert compare_run(motor_speed_run(), LIMITS)["energy.actual_J"].note == \
        "load side from the measured motor speeds and forces (the link reports no energies)"
    no_clock = motor_speed_run()
    del no_clock.topics["/feedback"]["t_s"]
    assert energies_J(no_clock) == (None, None)
    one_speed = motor_speed_run()
    del one_speed.topics["/feedback"]["crowd_speed_rpm"]
    assert energies_J(one_speed) == (None, None)
    assert energies_J(motor_speed_run(attachments={"rig.toml": b"[limits]\nV_n_m3 = 0.2\n"})) == (None, None)
    # the rig is the attachment named rig*.toml, not any TOML
    other = {"scenario.toml": RIG.replace(b"radius_m = 0.5", b"radius_m = 5.0"), "rig.toml": RIG}
    assert energies_J(motor_speed_run(attachments=other))[1] == pytest.approx(want)
    assert energies_J(motor_speed_run(attachments={"scenario.toml": RIG})) == (None, None)


def test_volume_from_the_fill_factor_and_fill_factor_columns_before_volumes():
    r = rec(feedback={"t_s": T, "extra.fill_factor": 0.5 * T}, metadata={"V_n_m3": "0.2"})
    assert actual_volume_m3(r) == pytest.approx(0.5 * 1.19 * 0.2)
    assert actual_volume_m3(rec(feedback={"t_s": T, "extra.fill_factor": 0.5 * T})) is None  # no V_n
    assert actual_volume_m3(rec(feedback={"t_s": T}, metadata={"V_n_m3": "0.2"})) is None
    # the plan's fill factor column wins over its volume (whatever V_n says)
    both = rec({"t_s": T, "fill_factor": 0.9 + 0 * T, "volume_m3": 0.1 + 0 * T},
               {"t_s": T, "extra.fill_factor": 0.8 + 0 * T}, metadata={"V_n_m3": "0.2"})
    assert fill_factors(both) == (pytest.approx(0.9), pytest.approx(0.8))
    # two finite plan samples are enough to read the plan at the feedback's end
    two = {"t_s": T, "fill_factor": np.where((T < 0.005) | (np.abs(T - 1.0) < 0.005), 0.9 * T, np.nan)}
    assert fill_factors(rec(two, {"t_s": T[:51], "extra.fill_factor": T[:51]}))[0] == pytest.approx(0.45)


def test_cycle_time_of_the_feedback_from_three_samples_on():
    assert cycle_s(rec(feedback={"t_s": np.array([0.0, 0.02, 0.05])})) == pytest.approx(0.025)
    t = np.array([0.0, 0.01, np.nan, 0.03, 0.04])
    assert cycle_s(rec(feedback={"t_s": t})) == pytest.approx(0.01)
    assert cycle_s(rec(feedback={"t_s": np.full(5, np.nan)})) is None


def test_runs_side_by_side_what_each_lacks():
    first = rec({"t_s": T, "hoist_speed_rpm": T, "crowd_force_N": T},
                {"t_s": T, "hoist_speed_rpm": T, "crowd_force_N": T}, metadata={"label": "ref"})
    nan_plan = rec({"t_s": np.full(N, np.nan)}, {"t_s": T, "hoist_speed_rpm": T + 1, "extra.volume_m3": 0.1 + 0 * T},
                   metadata={"label": "cut"}, truncated=True)
    no_plan = rec(feedback={"t_s": T, "extra.volume_m3": 0.1 + 0 * T, "extra.hoist_energy_J": T,
                            "extra.crowd_energy_J": T, "crowd_force_N": T},
                  attachments={"rig.toml": b"[objective]\nweights = [1, 0, 0]\nJ1_s = [0, 10]\nJ2 = [0, 1]\n"
                                           b"J3_kWh_m3 = [0, 1]\n[limits]\nV_n_m3 = 0.2\n"})
    a, b, c = summarise_runs([first, nan_plan, no_plan])
    assert (a.label, b.label, c.label) == ("ref", "cut", "mem")
    assert a.truncated is False and b.truncated is True
    assert math.isnan(b.t_f_s) and b.energy_per_volume_kWh_m3 is None and b.V_m3 == pytest.approx(0.1)
    assert b.rmse_vs_reference == {"hoist_speed_rpm": pytest.approx(1.0)}
    assert c.t_f_s is None and c.J_actual is None and c.rmse_vs_reference == {"crowd_force_N": 0.0}
