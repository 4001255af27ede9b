"""Export: rope/handle speed -> motor rpm -> deadband -> mA -> counts. Property tests (hypothesis):
setpoints never leave the signal range and never command more than rated speed."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hil.rig import load_rig
from planner import signal as sig
from planner.export import (
    crowd_speed_rpm,
    hoist_speed_rpm,
    setpoints_mA,
    speed_at_rated_m_s,
    to_profile,
)
from planner.profile import SetpointProfile

RIG = load_rig()
speeds = arrays(np.float64, st.integers(1, 50),
                elements=st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False))
signals = st.builds(
    lambda rng, db, fs: RIG.signal.model_copy(update={"range": rng, "deadband_rpm": db,
                                                      "hoist_full_scale_rpm": fs, "crowd_full_scale_rpm": fs}),
    st.sampled_from(["0-20mA", "4-20mA"]), st.floats(0, 200), st.floats(500, 3000))


@settings(max_examples=150, deadline=None)
@given(v_r=speeds, r_dot=speeds, theta_dot=speeds, signal=signals)
def test_setpoints_stay_in_the_signal_range_and_under_rated_speed(v_r, r_dot, theta_dot, signal):
    n = min(len(v_r), len(r_dot), len(theta_dot))
    h_rpm = hoist_speed_rpm(v_r[:n], RIG.drives.hoist)
    c_rpm = crowd_speed_rpm(r_dot[:n], theta_dot[:n], RIG.drives.crowd)
    h_mA, c_mA = setpoints_mA(h_rpm, c_rpm, RIG.drives, signal)
    for mA, drive, name in ((h_mA, RIG.drives.hoist, "hoist"), (c_mA, RIG.drives.crowd, "crowd")):
        assert np.all(mA >= signal.zero_mA - 1e-12) and np.all(mA <= 20.0 + 1e-12)
        commanded = sig.mA_to_rpm(mA, sig.full_scale_rpm(signal, name), signal)
        assert np.all(commanded <= drive.rated_speed_rpm * (1 + 1e-12))
        counts = sig.mA_to_counts(mA, signal)
        assert np.all(counts >= 0) and np.all(counts <= signal.counts_full_scale)


@settings(max_examples=80, deadline=None)
@given(v=arrays(np.float64, 20, elements=st.floats(0, 0.5)))
def test_faster_rope_never_gets_a_smaller_setpoint(v):
    v = np.sort(v)
    h_mA, _ = setpoints_mA(hoist_speed_rpm(v, RIG.drives.hoist), np.zeros_like(v), RIG.drives, RIG.signal)
    assert np.all(np.diff(h_mA) >= -1e-12)


def test_deadband_and_full_scale():
    s = RIG.signal
    h = RIG.drives.hoist
    below = s.deadband_rpm * 0.99
    h_mA, c_mA = setpoints_mA(np.array([below, 0.0, h.rated_speed_rpm, 5 * h.rated_speed_rpm]),
                              np.array([below, -100.0, 0.0, 0.0]), RIG.drives, s)
    assert list(h_mA[:2]) == [0.0, 0.0] and list(c_mA[:2]) == [0.0, 0.0]
    assert h_mA[2] == pytest.approx(20.0) and h_mA[3] == pytest.approx(20.0)
    four = s.model_copy(update={"range": "4-20mA"})
    # 20 mA is the full scale (the Table 2 rope speed, docs/fmu.md), not the rated speed
    h4, _ = setpoints_mA(np.array([0.0, s.hoist_full_scale_rpm / 2]), np.zeros(2), RIG.drives, four)
    assert h4[0] == pytest.approx(4.0) and h4[1] == pytest.approx(12.0)
    # the rated rope speed maps to 20 mA
    rated_mA, _ = setpoints_mA(hoist_speed_rpm(np.array([speed_at_rated_m_s(h)]), h), np.zeros(1), RIG.drives, s)
    assert float(rated_mA[0]) == pytest.approx(20.0)


def _series(T=3.0, n=301):
    t = np.linspace(0, T, n)
    bump = np.sin(np.pi * t / T) ** 2
    return {
        "t_s": t, "hoist_speed_rpm": 1500 * bump, "crowd_speed_rpm": 900 * bump,
        "hoist_force_N": 1e4 * bump, "crowd_force_N": -2e3 * bump, "rope_speed_m_s": 0.2 * bump,
        "handle_speed_m_s": 0.1 * bump, "teeth_y_m": 1.9 + t, "teeth_z_m": 0.5 * t,
        "volume_m3": 0.05 * t,
    }


def test_profile_is_sampled_at_the_plc_cycle_and_round_trips_through_csv(tmp_path):
    s = _series()
    prof = to_profile(s, RIG, {"method": "ptp"})
    dt = np.diff(prof.time_s)
    assert np.allclose(dt, RIG.plc.cycle_s)
    assert prof.time_s[0] == 0.0 and prof.duration_s == pytest.approx(3.0)
    assert prof["hoist_setpoint_mA"].max() == pytest.approx(20.0)  # 1500 rpm clipped at rated 1460
    assert prof["hoist_speed_rpm"].max() == pytest.approx(1500, rel=1e-3)  # the plan itself is kept
    assert np.all(prof["hoist_setpoint_counts"] <= RIG.signal.counts_full_scale)
    assert prof["crowd_setpoint_counts"][len(prof) // 2] == pytest.approx(
        round(900 / RIG.signal.crowd_full_scale_rpm * RIG.signal.counts_full_scale), abs=30)
    back = SetpointProfile.read_csv(prof.write_csv(tmp_path / "setpoints.csv"))
    assert len(back) == len(prof)
    np.testing.assert_allclose(back["crowd_setpoint_mA"], prof["crowd_setpoint_mA"], rtol=1e-5, atol=1e-6)
    # a duration that is not a whole number of cycles ends on the last instant of the dig
    odd = to_profile(_series(T=3.004, n=301), RIG)
    assert odd.time_s[-1] == pytest.approx(3.004) and odd.time_s[-2] == pytest.approx(3.0)


def test_a_setpoint_table_that_is_not_text_is_a_profile_error_naming_the_file(tmp_path):
    from planner.profile import ProfileError

    png = tmp_path / "setpoints.csv"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00binary")
    with pytest.raises(ProfileError, match="setpoints.csv: cannot read setpoint table"):
        SetpointProfile.read_csv(png)
    huge = tmp_path / "huge.csv"
    huge.write_text("time_s," + "x" * 200_000 + "\n")  # one field beyond the csv module's limit
    with pytest.raises(ProfileError, match="huge.csv: cannot read setpoint table"):
        SetpointProfile.read_csv(huge)
    with pytest.raises(ProfileError, match="missing.csv: cannot read"):
        SetpointProfile.read_csv(tmp_path / "missing.csv")


def test_a_bad_value_in_the_setpoint_table_names_its_line_and_column(tmp_path):
    from planner.profile import REQUIRED, ProfileError

    head = ",".join(REQUIRED)
    ok = ",".join("0" for _ in REQUIRED)
    for cell, problem in (("fast", "'fast' is not a number"), ("nan", "NaN or infinite value")):
        row = ok.split(",")
        row[REQUIRED.index("crowd_setpoint_mA")] = cell
        f = tmp_path / "setpoints.csv"
        f.write_text(f"{head}\n{ok}\n{','.join(row)}\n")
        with pytest.raises(ProfileError, match=rf"setpoints.csv: line 3: column crowd_setpoint_mA: {problem}"):
            SetpointProfile.read_csv(f)


def test_a_setpoint_table_saved_with_a_byte_order_mark_reads(tmp_path):
    prof = to_profile(_series(), RIG)
    plain = prof.write_csv(tmp_path / "plain.csv")
    bom = tmp_path / "excel.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes() + b"\r\n")  # as an editor saves it: BOM, blank last line
    back = SetpointProfile.read_csv(bom)
    np.testing.assert_array_equal(back.time_s, SetpointProfile.read_csv(plain).time_s)
