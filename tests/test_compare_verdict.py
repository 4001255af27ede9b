"""The verdict of a comparison at its boundaries: every limit is an upper bound that the value
itself meets (≤, inclusive) and the next float above fails; a missing value is never a pass;
each number a limit is checked against comes from the right columns of the recording.

One real recording (written by the recorder, read back) for the limits; small in-memory
recordings (the reader's `Recording`) for the fallbacks each metric has."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from logs.compare import (
    Metric,
    RunComparison,
    _check,
    compare_run,
    cycle_s,
    energies_J,
    fill_factors,
    nominal_volume_m3,
    objective_J,
    other_energies_J,
    summarise_runs,
)
from logs.limits import Comparison
from logs.reader import Recording, read_recording
from logs.synthetic import Response, record_synthetic_run, synthetic_profile

WIDE = Comparison(speed_rmse_pct_max=100.0, force_rmse_pct_max=100.0, speed_lag_s_max=1.0, fill_factor_error_max=1.0,
                  timing_p99_lateness_s_max=1.0, overruns_pct_max=100.0, energy_error_pct_max=100.0,
                  error_events_max=10)
LIMIT_OF = {  # the metric each limit bounds
    "speed_rmse_pct_max": ("hoist_speed.rmse_pct", "crowd_speed.rmse_pct"),
    "force_rmse_pct_max": ("hoist_force.rmse_pct", "crowd_force.rmse_pct"),
    "speed_lag_s_max": ("hoist_speed.lag_s", "crowd_speed.lag_s"),
    "fill_factor_error_max": ("fill_factor.error",),
    "timing_p99_lateness_s_max": ("timing.lateness_p99_s",),
    "overruns_pct_max": ("timing.overruns_pct",),
    "energy_error_pct_max": ("energy.error_pct",),
    "error_events_max": ("events.errors",),
}


@pytest.fixture(scope="module")
def imperfect(tmp_path_factory):
    """A run off its plan in every respect a limit bounds (all values > 0)."""
    path = record_synthetic_run(
        tmp_path_factory.mktemp("verdict") / "imperfect.mcap", synthetic_profile(3.0),
        Response(delay_cycles=3, speed_gain=0.97, force_gain=1.03, fill_factor_offset=-0.02, energy_gain=1.07,
                 lateness_s=0.001, late_cycles=(10, 20)),
        events=((1.0, "error", "fault", "inverter fault 7"), (1.5, "error", "trip", "x"), (2.0, "warning", "w", "y")))
    return read_recording(path)


def test_each_limit_is_met_by_the_value_itself_and_failed_just_above_it(imperfect):
    values = {m.name: m.value for m in compare_run(imperfect, WIDE).metrics}
    assert values["events.errors"] == 2.0 and values["timing.overruns_pct"] == pytest.approx(100 * 2 / 301)
    assert values["hoist_speed.lag_s"] == pytest.approx(0.03, abs=0.003)
    assert values["energy.error_pct"] == pytest.approx(7.0, rel=0.02)
    tight = {}
    for key, metrics in LIMIT_OF.items():
        v = max(abs(values[m]) for m in metrics)
        assert v > 0, key
        tight[key] = int(v) if key == "error_events_max" else v
    at = compare_run(imperfect, Comparison(**tight))
    assert at.passed and not at.failures, [f"{m.name} {m.value} {m.limit}" for m in at.failures]
    for key, metrics in LIMIT_OF.items():
        below = dict(tight)
        below[key] = tight[key] - 1 if key == "error_events_max" else math.nextafter(tight[key], 0.0)
        comp = compare_run(imperfect, Comparison(**below))
        worst = max(metrics, key=lambda m: abs(values[m]))
        assert not comp.passed and worst in {m.name for m in comp.failures}, key
        assert {m.name for m in comp.failures} <= set(metrics), key
        assert comp[worst].status == "FAIL" and comp[worst].limit == float(below[key])


def test_the_metrics_a_user_reads_are_those_of_the_run(imperfect):
    comp = compare_run(imperfect, WIDE)
    assert comp["events.errors"].note == "fault, trip"
    assert comp["timing.overruns_pct"].note == "2 of 301 cycles"
    assert comp["fill_factor.error"].value == pytest.approx(0.02, abs=0.002)
    assert comp["fill_factor.actual"].value == pytest.approx(comp["fill_factor.planned"].value - 0.02, abs=0.002)
    assert comp["hoist_speed.lag_s"].note == f"{comp['hoist_speed.lag_s'].value / 0.01:.2f} cycles of 10 ms"
    assert comp["timing.lateness_max_s"].value >= comp["timing.lateness_p99_s"].value >= \
        comp["timing.lateness_p50_s"].value > 0
    assert comp["timing.write_rtt_p99_s"].value == pytest.approx(2e-4)
    assert comp["timing.read_rtt_p99_s"].value == pytest.approx(2e-4)
    assert comp["hoist_speed.rmse"].note == "301 samples" and comp["hoist_speed.rmse"].unit == "rpm"
    assert comp["crowd_force.max_error"].unit == "N"
    assert comp["recording.complete"].passed is True and comp["recording.complete"].value == 1.0
    assert comp.label == "synthetic" and not comp.truncated and comp.notes == []
    d = comp.to_dict()
    assert d["passed"] is True and d["label"] == "synthetic"
    row = next(m for m in d["metrics"] if m["name"] == "events.errors")
    assert row == {"name": "events.errors", "value": 2.0, "unit": "events", "limit": 10.0, "bound": "max",
                   "status": "PASS", "passed": True, "note": "fault, trip"}


def test_a_value_over_its_limit_fails_in_either_sign_where_it_is_a_magnitude():
    assert _check("x", 0.3, "s", 0.3, absolute=True).passed is True
    assert _check("x", -0.3, "s", 0.3, absolute=True).passed is True
    assert _check("x", -0.3000001, "s", 0.3, absolute=True).passed is False
    assert _check("x", -5.0, "s", 0.3).passed is True  # a plain upper bound
    assert _check("x", 0.31, "s", 0.3).passed is False


@pytest.mark.parametrize("value", [None, math.nan, math.inf, -math.inf])
def test_a_value_the_recording_lacks_is_not_evaluated_never_passed(value):
    m = _check("x", value, "s", 1.0)
    assert m.passed is None and m.value is None and m.status == "N/A" and m.note == "not in the recording"
    assert _check("x", value, "s", 1.0, "why").note == "why"
    assert RunComparison([m], True)["x"].value_text() == "n/a"


def test_metric_texts():
    assert Metric("a", 1.0, "", None).status == "-" and Metric("a", 1.0, "", None).limit_text() == ""
    assert Metric("a", 1.0, "", 2.5, True).status == "PASS" and Metric("a", 1.0, "", 2.5, False).status == "FAIL"
    assert Metric("a", 1.0, "", 2.5).limit_text() == "≤ 2.5"
    assert Metric("a", 1.0, "", 1.0, True, bound="equal").limit_text() == "= 1"
    assert Metric("a", 1.234567, "").value_text() == "1.235"
    assert Metric("a", 99999.0, "").value_text() == "1e+05"
    assert Metric("a", 1e5, "").value_text() == "100000"
    assert Metric("a", -1234567.0, "").value_text() == "-1.23457e+06"
    assert Metric("a", None, "").value_text() == "n/a" and not Metric("a", 1.0, "").checked


def test_a_comparison_is_looked_up_by_metric_name_and_lists_only_its_failures():
    ms = [Metric("a", 1.0, "", 2.0, True), Metric("b", 3.0, "", 2.0, False), Metric("c", None, "", 2.0, None),
          Metric("d", math.inf, "J")]
    comp = RunComparison(ms, False, "run")
    assert comp["b"] is ms[1] and comp.get("c") is ms[2] and comp.get("zz") is None
    with pytest.raises(KeyError):
        comp["zz"]
    assert comp.failures == [ms[1]]
    rows = comp.to_dict()["metrics"]
    assert rows[3]["value"] is None and rows[2]["value"] is None and rows[0]["value"] == 1.0
    assert [r["status"] for r in rows] == ["PASS", "FAIL", "N/A", "-"]


# -- in-memory recordings ---------------------------------------------------------------------
def rec(plan=None, feedback=None, timing=None, events=None, metadata=None, plan_meta=None, attachments=None,
        truncated=False) -> Recording:
    topics = {"/plan": plan or {}, "/feedback": feedback or {}, "/timing": timing or {}}
    if events:
        topics["/events"] = {k: np.array([e[k] for e in events], dtype=object) for k in ("level", "kind", "message")}
    return Recording(Path("mem.mcap"), dict(metadata or {}), dict(attachments or {}), topics, truncated, 0,
                     {"plan": dict(plan_meta or {})})


T = np.linspace(0.0, 2.0, 201)


def test_fill_factor_from_volume_and_the_nominal_volume_when_no_fill_column():
    plan = {"t_s": T, "volume_m3": 0.1 * T}
    fb = {"t_s": T[:101], "extra.volume_m3": 0.09 * T[:101]}
    r = rec(plan, fb, metadata={"V_n_m3": "0.2"})
    planned, actual = fill_factors(r)
    assert planned == pytest.approx(0.1 * 1.0 / 0.2) and actual == pytest.approx(0.09 / 0.2)  # at the feedback's end
    # V_n from the plan's metadata, else from an attached rig file
    assert nominal_volume_m3(rec(plan_meta={"V_n_m3": "0.3"})) == 0.3
    assert nominal_volume_m3(rec(attachments={"rig.toml": b"[limits]\nV_n_m3 = 0.4\n"})) == 0.4
    assert nominal_volume_m3(rec(attachments={"a.toml": b"[limits\n", "b.toml": b"[limits]\nV_n_m3 = 0.5\n"})) == 0.5
    assert nominal_volume_m3(rec(attachments={"rig.json": b"{}"})) is None
    assert nominal_volume_m3(rec(metadata={"V_n_m3": "nan"})) is None
    # no V_n: the planned fill factor from the plan's metadata, the actual unknown
    planned, actual = fill_factors(rec(plan, fb, plan_meta={"fill_factor": "0.93"}))
    assert (planned, actual) == (0.93, None)


def test_fill_factor_columns_are_read_at_the_last_finite_feedback():
    plan = {"t_s": T, "fill_factor": T / 2}
    ff = np.where(T[:151] > 1.0, np.nan, T[:151] / 2.2)
    planned, actual = fill_factors(rec(plan, {"t_s": T[:151], "extra.fill_factor": ff}))
    assert planned == pytest.approx(0.5) and actual == pytest.approx(1.0 / 2.2)
    # a plan with one finite sample cannot be interpolated: the metadata's value is used
    one = {"t_s": T, "fill_factor": np.where(T == 0.0, 0.0, np.nan)}
    assert fill_factors(rec(one, {"t_s": T, "extra.fill_factor": T}, metadata={"plan_fill_factor": "0.8"}))[0] == 0.8


def _forces_and_speeds():
    plan = {"t_s": T, "hoist_force_N": np.full_like(T, 1000.0), "rope_speed_m_s": np.full_like(T, 0.2),
            "crowd_force_N": np.full_like(T, -500.0), "handle_speed_m_s": np.full_like(T, 0.1)}
    fb = {"t_s": T, "hoist_force_N": np.full_like(T, 1100.0), "crowd_force_N": np.full_like(T, -500.0),
          "extra.rope_speed_m_s": np.full_like(T, 0.2), "extra.handle_speed_m_s": np.full_like(T, 0.1)}
    return plan, fb


def test_energy_by_eq_15_16_from_forces_and_speeds_on_both_sides():
    plan, fb = _forces_and_speeds()
    e_p, e_a = energies_J(rec(plan, fb))
    assert e_p == pytest.approx((1000 * 0.2 - 500 * 0.1) * 2.0)
    assert e_a == pytest.approx((1100 * 0.2 - 500 * 0.1) * 2.0)
    comp = compare_run(rec(plan, fb), WIDE)
    assert comp["energy.error_pct"].value == pytest.approx(100 * 20 * 2.0 / 300)
    assert comp["energy.actual_J"].note == "load side ∫F·v dt, Eq. 15-16"
    # the plan's cumulative columns win over its forces, read at the end of the feedback
    plan2 = {**plan, "hoist_energy_J": 100.0 * T, "crowd_energy_J": 10.0 * T}
    fb2 = {**fb, "t_s": T[:101]}
    fb2 = {k: v[:101] for k, v in fb2.items()}
    e_p, e_a = energies_J(rec(plan2, fb2))
    assert e_p == pytest.approx(110.0) and e_a == pytest.approx((1100 * 0.2 - 500 * 0.1) * 1.0)


def test_energy_of_a_plc_without_energies_from_motor_speeds_and_the_attached_rig():
    plan, _ = _forces_and_speeds()
    rig = b"[drives.hoist]\nradius_m = 0.5\ngear_ratio = 10.0\n[drives.crowd]\nradius_m = 0.1\ngear_ratio = 5.0\n"
    rpm = 60 / (2 * math.pi)  # 1 rad/s at the motor
    fb = {"t_s": T, "hoist_force_N": np.full_like(T, 1000.0), "crowd_force_N": np.full_like(T, 200.0),
          "hoist_speed_rpm": np.full_like(T, 4 * rpm), "crowd_speed_rpm": np.full_like(T, 10 * rpm)}
    r = rec(plan, fb, attachments={"rig.toml": rig})
    _, e_a = energies_J(r)
    assert e_a == pytest.approx((1000 * 4 * 0.5 / 10 + 200 * 10 * 0.1 / 5) * 2.0)
    assert compare_run(r, WIDE)["energy.actual_J"].note.startswith("load side from the measured motor speeds")
    assert energies_J(rec(plan, fb, attachments={"rig.toml": b"[drives.hoist]\nradius_m = 1\n"})) == (None, None)
    bad = rig.replace(b"gear_ratio = 5.0", b"gear_ratio = \"x\"")
    assert energies_J(rec(plan, fb, attachments={"rig.toml": bad})) == (None, None)


def test_a_plan_that_regenerates_is_compared_by_magnitude():
    plan, fb = _forces_and_speeds()
    plan["hoist_force_N"] = np.full_like(T, -1000.0)
    fb["hoist_force_N"] = np.full_like(T, -1100.0)
    comp = compare_run(rec(plan, fb), WIDE)
    assert comp["energy.planned_J"].value < 0
    assert comp["energy.error_pct"].value == pytest.approx(100 * 40 / 500)


def test_motor_shaft_and_electrical_energies_are_reported_under_their_own_names():
    fb = {"t_s": T, "extra.hoist_power_W": np.full_like(T, 30.0), "extra.crowd_power_W": np.full_like(T, 20.0)}
    assert other_energies_J(rec(feedback=fb)) == {"energy.motor_shaft_J": pytest.approx(100.0)}
    fb = {"t_s": T, **{f"extra.{d}_{k}_energy_J": np.full_like(T, v) for d, (k, v) in
                       (("hoist", ("shaft", 5.0)), ("crowd", ("shaft", 6.0)))},
          "extra.hoist_electrical_energy_J": np.full_like(T, 7.0), "extra.crowd_electrical_energy_J": np.full_like(T, 9.0),
          "extra.volume_m3": np.full_like(T, 0.5)}
    r = rec(feedback=fb)
    assert other_energies_J(r) == {"energy.motor_shaft_J": 11.0, "energy.electrical_J": 16.0}
    comp = compare_run(r, WIDE)
    assert comp["energy.electrical_per_volume_kWh_m3"].value == pytest.approx(16.0 / 3.6e6 / 0.5)
    assert comp["energy.motor_shaft_J"].limit is None


def test_cycle_time_from_the_run_then_the_plan_then_the_feedback():
    assert cycle_s(rec(metadata={"cycle_s": "0.004"}, plan_meta={"cycle_s": "0.01"})) == 0.004
    assert cycle_s(rec(plan_meta={"cycle_s": "0.01"})) == 0.01
    assert cycle_s(rec(feedback={"t_s": np.array([0.0, 0.02, 0.04, 0.07])})) == pytest.approx(0.02)
    assert cycle_s(rec(feedback={"t_s": np.array([0.0, 0.02])})) is None


def test_a_recording_without_data_fails_only_where_it_is_cut_off():
    comp = compare_run(rec(truncated=True), WIDE)
    assert not comp.passed and [m.name for m in comp.failures] == ["recording.complete"]
    assert "no /feedback messages: nothing to compare" in comp.notes
    for name in ("hoist_speed.rmse_pct", "hoist_speed.lag_s", "crowd_force.rmse_pct", "fill_factor.error",
                 "energy.error_pct", "timing.lateness_p99_s", "timing.overruns_pct"):
        assert comp[name].passed is None and comp[name].limit is not None, name
    assert comp["hoist_speed.rmse_pct"].note == "no hoist_speed_rpm in the plan"
    assert comp["timing.overruns_pct"].note == "no /timing messages"
    assert comp.get("crowd_force.lag_s") is None  # forces have no lag metric
    # an intact recording without data passes nothing it cannot show, and fails nothing
    assert compare_run(rec(), WIDE).passed


def test_error_events_count_only_level_error():
    ev = [{"level": "error", "kind": "fault", "message": ""}, {"level": "warning", "kind": "w", "message": ""},
          {"level": "error", "kind": "fault", "message": ""}]
    comp = compare_run(rec(events=ev), WIDE.model_copy(update={"error_events_max": 1}))
    assert comp["events.errors"].value == 2.0 and comp["events.errors"].passed is False
    assert comp["events.errors"].note == "fault"


RIG = {"objective": {"weights": [0.5, 0.3, 0.2], "J1_s": [5.0, 15.0], "J2": [0.0, 0.5], "J3_kWh_m3": [0.0, 0.1]},
       "limits": {"V_n_m3": 0.2}}


def test_objective_of_the_actual_run_by_eq_17():
    j = objective_J(10.0, 0.18, 0.05 * 3.6e6 * 0.18, RIG)
    assert j == pytest.approx(0.5 * 0.5 + 0.3 * (0.1 / 0.5) + 0.2 * 0.5)
    assert objective_J(10.0, 0.0, 1.0, RIG) is None and objective_J(10.0, -0.1, 1.0, RIG) is None
    assert objective_J(10.0, 0.18, 1.0, {"limits": {"V_n_m3": 0.2}}) is None


def test_summary_of_runs_against_the_first(imperfect, tmp_path):
    rig = (b"[objective]\nweights = [0.5, 0.3, 0.2]\nJ1_s = [5.0, 15.0]\nJ2 = [0.0, 0.5]\nJ3_kWh_m3 = [0.0, 0.1]\n"
           b"[limits]\nV_n_m3 = 0.16\n")
    other = rec({"t_s": T, "hoist_speed_rpm": T}, {"t_s": T, "hoist_speed_rpm": T + 3.0,
                                                   "extra.volume_m3": np.full_like(T, 0.15),
                                                   "extra.hoist_energy_J": np.full_like(T, 500.0),
                                                   "extra.crowd_energy_J": np.full_like(T, 40.0)},
                attachments={"rig.toml": rig}, metadata={"plant_set": "ideal", "V_n_m3": "0.16"})
    first = rec({"t_s": T, "hoist_speed_rpm": T}, {"t_s": T, "hoist_speed_rpm": T.copy()}, plan_meta={"J": "0.4",
                                                                                                       "t_f_s": "1.5"})
    a, b = summarise_runs([first, other])
    assert a.rmse_vs_reference == {"hoist_speed_rpm": 0.0} and b.rmse_vs_reference["hoist_speed_rpm"] == pytest.approx(3.0)
    assert (a.J, a.t_f_s, a.J_actual, a.V_m3) == (0.4, 1.5, None, None)
    assert b.t_f_s == 2.0 and b.V_m3 == 0.15 and b.fill_factor == pytest.approx(0.15 / 0.16)
    assert b.energy_per_volume_kWh_m3 == pytest.approx(540.0 / 3.6e6 / 0.15)
    assert b.J_actual == pytest.approx(objective_J(2.0, 0.15, 540.0, {
        "objective": {"weights": [0.5, 0.3, 0.2], "J1_s": [5.0, 15.0], "J2": [0.0, 0.5], "J3_kWh_m3": [0.0, 0.1]},
        "limits": {"V_n_m3": 0.16}}))
    assert b.plant_set == "ideal" and a.plant_set == "" and not b.truncated
    assert summarise_runs([]) == []


def test_the_comparison_limits_refuse_what_no_run_could_meet_or_fail():
    base = WIDE.model_dump()
    for key, bad in (("speed_rmse_pct_max", 0.0), ("speed_lag_s_max", -0.1), ("overruns_pct_max", 100.5),
                     ("overruns_pct_max", -1.0), ("error_events_max", -1), ("energy_error_pct_max", 0.0)):
        with pytest.raises(ValueError, match=key):
            Comparison(**{**base, key: bad})
    assert Comparison(**{**base, "overruns_pct_max": 0.0, "error_events_max": 0}).error_events_max == 0
    assert Comparison(**{**base, "overruns_pct_max": 100.0}).overruns_pct_max == 100.0
