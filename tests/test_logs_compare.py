"""Comparison metrics and PASS/FAIL limits on recordings crafted to pass and to fail each one."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hil.rig import load_rig
from logs.compare import align, compare_run, lag_s, r_squared, rmse, signal_stats, summarise_runs
from logs.junit import write_junit
from logs.limits import Comparison
from logs.reader import read_recording
from logs.report import run_span_s
from logs.synthetic import Response, record_synthetic_run, synthetic_profile

LIMITS = Comparison(speed_rmse_pct_max=5.0, force_rmse_pct_max=8.0, speed_lag_s_max=0.3, fill_factor_error_max=0.05,
                    timing_p99_lateness_s_max=0.004, overruns_pct_max=0.5, energy_error_pct_max=10.0, error_events_max=0)
PROFILE = synthetic_profile(4.0)


def _run(tmp_path, name, **kw):
    events = kw.pop("events", ())
    path = record_synthetic_run(tmp_path / f"{name}.mcap", PROFILE, Response(**kw), events=events)
    return read_recording(path)


# -- the math ---------------------------------------------------------------------------------
def test_lag_finds_a_known_delay_with_gain_offset_and_noise():
    t = np.arange(0.0, 12.0, 0.01)
    planned = 1200 * np.sin(np.pi * t / 12) ** 2 + 50
    rng = np.random.default_rng(0)
    for delay in (0.0, 0.01, 0.137, 0.42):
        actual = 0.9 * (1200 * np.sin(np.pi * (t - delay) / 12) ** 2 + 50) - 30 + rng.normal(0, 3, len(t))
        assert lag_s(t, planned, actual) == pytest.approx(delay, abs=0.004)
    # Actual ahead of the plan gives a negative lag.
    assert lag_s(t, planned, np.interp(t + 0.2, t, planned)) == pytest.approx(-0.2, abs=1e-3)
    assert math.isnan(lag_s(t, np.full_like(t, 3.0), planned))  # a flat plan has no lag


def test_a_lag_at_the_edge_of_the_search_window_is_no_measurement():
    t = np.arange(0.0, 12.0, 0.01)
    planned = 1200 * np.sin(np.pi * t / 12) ** 2
    # A delay beyond the ±1 s window: the best score sits on the window's edge.
    late = np.interp(t - 1.6, t, planned, left=0.0)
    assert math.isnan(lag_s(t, planned, late, max_lag_s=1.0))
    assert lag_s(t, planned, late, max_lag_s=2.0) == pytest.approx(1.6, abs=0.01)  # inside a wider one


def test_a_signal_that_barely_moves_reports_lag_not_evaluated_not_failed(tmp_path):
    """A run whose crowd hardly moved (cut off early, say): its lag is N/A, not a FAIL at the
    window's edge."""
    rec = _run(tmp_path, "still", speed_gain=0.0, speed_noise_rpm=2.0)
    for sig in ("hoist_speed", "crowd_speed"):
        lag = compare_run(rec, LIMITS)[f"{sig}.lag_s"]
        assert lag.passed is None and lag.status == "N/A", lag
        assert "no correlation peak" in lag.note


def test_rmse_r2_and_alignment_on_the_run_clock():
    t_plan = np.array([0.0, 1.0, 2.0])
    y_plan = np.array([0.0, 10.0, 20.0])
    t_act = np.array([-0.5, 0.5, 1.5, 2.5])  # samples outside the plan's span are not compared
    t, p, a = align(t_plan, y_plan, t_act, np.array([9.0, 6.0, 14.0, 9.0]))
    np.testing.assert_allclose(t, [0.5, 1.5])
    np.testing.assert_allclose(p, [5.0, 15.0])
    assert rmse(p, a) == pytest.approx(1.0)
    assert r_squared(p, p) == 1.0
    assert r_squared(np.array([1.0, 2, 3]), np.array([3.0, 2, 1])) == pytest.approx(1 - 8 / 2)
    st = signal_stats(t_plan, y_plan, t_act, np.array([9.0, 6.0, 14.0, 9.0]))
    assert st.rmse_pct == pytest.approx(100 * 1.0 / 20.0) and st.max_error == pytest.approx(1.0) and st.samples == 2


# -- crafted recordings -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def good(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("good"), "good")


def test_a_good_run_passes_every_limit_and_reports_the_co_simulation_latency(good):
    comp = compare_run(good, LIMITS)
    assert comp.passed, [f"{m.name}={m.value}" for m in comp.failures]
    checked = {m.name: m for m in comp.metrics if m.checked}
    assert set(checked) == {
        "hoist_speed.rmse_pct", "crowd_speed.rmse_pct", "hoist_force.rmse_pct", "crowd_force.rmse_pct",
        "hoist_speed.lag_s", "crowd_speed.lag_s", "fill_factor.error", "energy.error_pct",
        "timing.lateness_p99_s", "timing.overruns_pct", "events.errors", "recording.complete"}
    assert all(m.passed is True for m in checked.values())
    # One cycle of latency (the actual answers one 10 ms step late) is reported, not hidden.
    assert comp["crowd_speed.lag_s"].value == pytest.approx(0.01, abs=0.003)
    assert "cycles" in comp["crowd_speed.lag_s"].note
    assert comp["hoist_speed.r2"].value > 0.99
    assert comp["fill_factor.planned"].value == pytest.approx(PROFILE["fill_factor"][-1], rel=1e-3)
    assert comp["energy.per_volume_kWh_m3"].value > 0


@pytest.mark.parametrize(
    ("name", "response", "failing"),
    [
        ("slow_speed", {"speed_gain": 0.8}, {"hoist_speed.rmse_pct", "crowd_speed.rmse_pct"}),
        ("weak_force", {"force_gain": 0.8}, {"hoist_force.rmse_pct", "crowd_force.rmse_pct"}),
        ("lagging", {"delay_cycles": 40, "speed_noise_rpm": 0.0}, {"hoist_speed.lag_s", "crowd_speed.lag_s"}),
        ("underfilled", {"fill_factor_offset": -0.1}, {"fill_factor.error"}),
        ("hungry", {"energy_gain": 1.3}, {"energy.error_pct"}),
        ("late", {"lateness_s": 0.006}, {"timing.lateness_p99_s"}),
        ("overrun", {"late_cycles": (100, 150, 200)}, {"timing.overruns_pct"}),
        ("faulted", {"events": ((2.0, "error", "fault", "crowd inverter fault 7"),)}, {"events.errors"}),
    ],
)
def test_each_limit_fails_on_a_run_crafted_to_exceed_it(tmp_path, name, response, failing):
    rec = _run(tmp_path, name, **response)
    limits = LIMITS
    if name == "lagging":
        # A 0.4 s delay also raises the RMSE; this case is about the lag alone.
        limits = LIMITS.model_copy(update={"speed_rmse_pct_max": 100.0, "force_rmse_pct_max": 100.0,
                                           "fill_factor_error_max": 1.0, "energy_error_pct_max": 100.0})
    comp = compare_run(rec, limits)
    assert not comp.passed
    assert {m.name for m in comp.failures} == failing
    if name == "lagging":
        assert comp["hoist_speed.lag_s"].value == pytest.approx(0.40, abs=0.01)
    if name == "faulted":
        assert comp["events.errors"].note == "fault"


def test_limits_of_the_rig_and_a_scenario_override(good):
    rig_limits = load_rig().comparison
    assert compare_run(good, rig_limits).passed
    strict = rig_limits.model_copy(update={"speed_rmse_pct_max": 0.01})
    comp = compare_run(good, strict)
    assert {m.name for m in comp.failures} == {"hoist_speed.rmse_pct", "crowd_speed.rmse_pct"}


def test_missing_data_is_not_evaluated_rather_than_passed(tmp_path, good):
    # A recording with a plan but no feedback (killed right after the start).
    data = good.path.read_bytes()
    cut = tmp_path / "early.mcap"
    cut.write_bytes(data[:2000])
    rec = read_recording(cut)
    comp = compare_run(rec, LIMITS)
    assert comp["hoist_speed.rmse_pct"].passed is None and comp["hoist_speed.rmse_pct"].status == "N/A"
    assert comp["fill_factor.error"].passed is None
    assert {m.name for m in comp.failures} == {"recording.complete"}
    assert not comp.passed
    # A yes/no check shows the value it requires, not an upper bound that 0 would meet.
    assert comp["recording.complete"].limit_text() == "= 1" and comp["recording.complete"].value == 0.0
    assert comp["hoist_speed.rmse_pct"].limit_text() == f"≤ {LIMITS.speed_rmse_pct_max:g}"


def test_junit_xml_names_the_failures(tmp_path, good):
    bad = _run(tmp_path, "bad", speed_gain=0.8, late_cycles=(10, 50, 90))
    path = write_junit([compare_run(good, LIMITS), compare_run(bad, LIMITS)], tmp_path / "junit.xml",
                       [run_span_s(good), run_span_s(bad)])
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites" and root.get("failures") == "3" and root.get("tests") == "24"
    suites = root.findall("testsuite")
    assert [s.get("failures") for s in suites] == ["0", "3"]
    failed = {c.get("name") for c in suites[1].findall("testcase") if c.find("failure") is not None}
    assert failed == {"hoist_speed.rmse_pct", "crowd_speed.rmse_pct", "timing.overruns_pct"}
    msg = suites[1].find("testcase[@name='timing.overruns_pct']/failure").get("message")
    assert "limit ≤ 0.5" in msg
    props = {p.get("name"): p.get("value") for p in suites[0].find("properties")}
    assert "hoist_speed.rmse.value" in props  # unlimited metrics travel as properties
    assert props["timing.overruns_pct.limit"] == "≤ 0.5" and props["timing.overruns_pct.status"] == "PASS"
    # A passing case says what it measured, not only "passed".
    ok = suites[0].find("testcase[@name='timing.overruns_pct']")
    assert ok.find("failure") is None and "timing.overruns_pct = " in ok.find("system-out").text
    assert "limit ≤ 0.5: PASS" in ok.find("system-out").text
    assert float(ok.get("time")) > 0  # the recorded span the case judged
    assert junit10_problems(ET.parse(path)) == []


# The Jenkins junit-10 schema (xunit-plugin), as rules: allowed attributes (required ones first
# in each tuple's first set), allowed children. Written from the schema's text.
_JUNIT10 = {
    "testsuites": ({"name", "time", "tests", "failures", "errors"}, set(), {"testsuite"}),
    "testsuite": ({"name", "tests", "failures", "errors", "group", "time", "skipped", "timestamp", "hostname", "id",
                   "package", "file", "log", "url"}, {"name", "tests", "failures", "errors"},
                  {"testsuite", "properties", "testcase", "system-out", "system-err"}),
    "properties": (set(), set(), {"property"}),
    "property": ({"name", "value"}, {"name", "value"}, set()),
    "testcase": ({"name", "time", "classname", "group"}, {"name"},
                 {"skipped", "error", "failure", "system-out", "system-err", "rerunFailure", "rerunError",
                  "flakyFailure", "flakyError"}),
    "failure": ({"type", "message"}, set(), set()),
    "error": ({"type", "message"}, set(), set()),
    "skipped": ({"type", "message"}, set(), set()),
    "system-out": (set(), set(), set()),
    "system-err": (set(), set(), set()),
}
_SUREFIRE_TIME = re.compile(r"^(([0-9]{0,3},)*[0-9]{3}|[0-9]{0,3})*(\.[0-9]*)?$")


def junit10_problems(tree: ET.ElementTree) -> list[str]:
    problems = []

    def walk(el, parent_children):
        if el.tag not in _JUNIT10 or (parent_children is not None and el.tag not in parent_children):
            problems.append(f"<{el.tag}> not allowed here")
            return
        allowed, required, children = _JUNIT10[el.tag]
        problems.extend(f"<{el.tag}> has no attribute {a!r}" for a in sorted(set(el.attrib) - allowed))
        problems.extend(f"<{el.tag}> lacks {a!r}" for a in sorted(required - set(el.attrib)))
        if el.tag in ("testsuites", "testsuite") and "time" in el.attrib and not _SUREFIRE_TIME.match(el.get("time")):
            problems.append(f"<{el.tag}> time {el.get('time')!r}")
        for child in el:
            walk(child, children)

    root = tree.getroot()
    if root.tag != "testsuites":
        problems.append(f"root is <{root.tag}>")
    walk(root, None)
    return problems


def test_the_junit10_check_finds_what_the_schema_forbids():
    root = ET.fromstring('<testsuites skipped="1"><testsuite name="a" tests="1" failures="0">'
                         '<testcase name="x"><properties/></testcase></testsuite></testsuites>')
    assert junit10_problems(ET.ElementTree(root)) == [
        "<testsuites> has no attribute 'skipped'", "<testsuite> lacks 'errors'", "<properties> not allowed here"]


def test_summary_of_several_runs_against_the_first(tmp_path, good):
    other = _run(tmp_path, "other", speed_gain=0.9, fill_factor_offset=-0.05)
    s = summarise_runs([good, other])
    assert s[0].rmse_vs_reference["hoist_speed_rpm"] == 0.0
    assert s[1].rmse_vs_reference["hoist_speed_rpm"] > 10.0
    assert s[0].J == pytest.approx(0.61) and s[0].t_f_s == pytest.approx(4.0)
    assert s[1].fill_factor == pytest.approx(s[0].fill_factor - 0.05, abs=0.002)
    assert s[0].energy_per_volume_kWh_m3 > 0


def test_energy_from_forces_and_speeds_when_no_energy_columns(tmp_path):
    """Eq. 15-16 on the plan (E_h = ∫F_h v_r dt, E_c = ∫F_c ṙ dt) against the same integral of
    the recorded forces and speeds, when neither side records cumulative energies. The motor
    shaft powers are reported beside it under their own name, never compared with the plan."""
    from logs.recorder import Recorder
    from planner.profile import SetpointProfile

    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    one = np.ones_like(t)
    prof = SetpointProfile({"time_s": t, "hoist_setpoint_mA": one, "crowd_setpoint_mA": one,
                            "hoist_speed_rpm": 100 * np.sin(t), "crowd_speed_rpm": 50 * np.sin(t),
                            "hoist_force_N": 1000 * one, "crowd_force_N": 500 * one,
                            "rope_speed_m_s": 0.1 * one, "handle_speed_m_s": 0.2 * one}, 0.01)
    path = tmp_path / "e.mcap"
    with Recorder(path, {}) as rec:
        rec.plan(prof, 0)
        for k, ts in enumerate(t.tolist()):
            rec.feedback(k, cycle=k, t_s=ts, hoist_speed_rpm=0.0, crowd_speed_rpm=0.0, hoist_force_N=1000.0,
                         crowd_force_N=500.0, status_word=0, fault_code=0, heartbeat_echo=0, cycle_counter=k,
                         extra={"rope_speed_m_s": 0.1, "handle_speed_m_s": 0.26,
                                "hoist_power_W": 150.0, "crowd_power_W": 200.0})
    comp = compare_run(read_recording(path), LIMITS)
    assert comp["energy.planned_J"].value == pytest.approx(2.0 * (1000 * 0.1 + 500 * 0.2))
    assert comp["energy.actual_J"].value == pytest.approx(2.0 * 230.0)
    assert comp["energy.error_pct"].value == pytest.approx(15.0)
    assert comp["energy.error_pct"].passed is False  # limit 10 %
    assert comp["energy.motor_shaft_J"].value == pytest.approx(2.0 * 350.0)  # beside it, not in the error
    assert comp["energy.motor_shaft_J"].limit is None


def test_energy_error_of_a_plan_with_negative_energy_is_positive_and_can_fail(tmp_path):
    """A plan that regenerates more than it spends (lowering the dipper) has E_h + E_c < 0; the
    error is still |actual - planned| in % of |planned|, not a negative number that passes."""
    from logs.recorder import Recorder
    from planner.profile import SetpointProfile

    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    one = np.ones_like(t)
    prof = SetpointProfile({"time_s": t, "hoist_setpoint_mA": one, "crowd_setpoint_mA": one,
                            "hoist_speed_rpm": 100 * np.sin(t), "crowd_speed_rpm": 50 * np.sin(t),
                            "hoist_force_N": 1000 * one, "crowd_force_N": 500 * one,
                            "rope_speed_m_s": -0.1 * one, "handle_speed_m_s": 0.02 * one}, 0.01)
    path = tmp_path / "regen.mcap"
    with Recorder(path, {}) as rec:
        rec.plan(prof, 0)
        for k, ts in enumerate(t.tolist()):
            rec.feedback(k, cycle=k, t_s=ts, hoist_speed_rpm=0.0, crowd_speed_rpm=0.0, hoist_force_N=1000.0,
                         crowd_force_N=500.0, status_word=0, fault_code=0, heartbeat_echo=0, cycle_counter=k,
                         extra={"rope_speed_m_s": 0.1, "handle_speed_m_s": 0.26})
    comp = compare_run(read_recording(path), LIMITS)
    assert comp["energy.planned_J"].value == pytest.approx(2.0 * (-100.0 + 10.0))
    assert comp["energy.error_pct"].value == pytest.approx(100.0 * (460.0 + 180.0) / 180.0)
    assert comp["energy.error_pct"].passed is False


def test_objective_of_an_actual_run_by_eq_17_with_the_rig_bounds():
    import tomllib

    from hil.rig import default_rig_text
    from logs.compare import objective_J

    rig = tomllib.loads(default_rig_text())
    # Table 5, 6-D poly: t_f 13.2 s, V 0.1452 m3, E_per 0.1061 kWh/m3.
    E_J = 0.1061 * 0.1452 * 3.6e6
    J = objective_J(13.2, 0.1452, E_J, rig)
    expected = 0.4 * (13.2 - 8) / 8 + 0.3 * abs(1 - 0.1452 / 0.16) / 2 + 0.3 * 0.1061 / 0.03
    assert J == pytest.approx(expected)
    assert objective_J(13.2, 0.1452, E_J, {}) is None  # no rig attached: not computable


def test_lag_of_a_long_run_is_found_by_the_blockwise_correlation(monkeypatch):
    # A plan longer than four correlation blocks: the correlation runs over blocks of the plan
    # (bounded memory for an hour at 1 kHz); the blocks must add up to the same correlation and
    # the same lag. Blocks of 1024 samples here (65536 in use) keep the run short: 12 000 samples.
    from logs import compare
    from logs.compare import _sliding_dot, lag_s

    monkeypatch.setattr(compare, "CORRELATE_BLOCK", 1 << 10)
    rng = np.random.default_rng(5)
    n, dt, delay = 12_000, 0.001, 7
    t = np.arange(n) * dt
    planned = np.sin(2 * np.pi * t / 4.0) + 0.3 * np.sin(2 * np.pi * t / 0.31)
    actual = np.concatenate([np.full(delay, planned[0]), planned[:-delay]]) + rng.normal(0, 0.01, n)
    core = planned[2000 : n - 2000] - planned[2000 : n - 2000].mean()
    assert len(core) > 4 * compare.CORRELATE_BLOCK
    import scipy.signal as sps

    np.testing.assert_allclose(_sliding_dot(actual, core), sps.correlate(actual, core, mode="valid"), rtol=1e-9,
                               atol=1e-6)
    assert lag_s(t, planned, actual) == pytest.approx(delay * dt, abs=0.2 * dt)
