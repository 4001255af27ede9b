"""The whole scaling chain, rpm -> mA -> counts and uA and back, as properties over any input
(either sign, NaN, both signal ranges): never outside the range, never above full scale,
monotonic, inverse where it must be, and each boundary exactly where the docstrings put it.
These are the checks that keep a wrong scaling from reaching a real inverter; they were written
against the survivors of mutation testing (docs/mutation.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.rig import load_rig
from planner import signal as sig

BASE = load_rig().signal
RANGES = {"0-20mA": BASE, "4-20mA": BASE.model_copy(update={"range": "4-20mA"})}
FS = BASE.hoist_full_scale_rpm
speeds = st.floats(min_value=-1e5, max_value=1e5, allow_nan=False)


@pytest.mark.parametrize("rng", RANGES)
@settings(max_examples=200, deadline=None)
@given(a=speeds, b=speeds)
def test_rpm_to_mA_stays_in_range_and_is_monotonic(rng, a, b):
    s = RANGES[rng]
    lo, hi = sorted((a, b))
    ma_lo, ma_hi = sig.rpm_to_mA(np.array([lo, hi]), FS, s)
    assert s.zero_mA <= ma_lo <= ma_hi <= sig.FULL_SCALE_mA


@pytest.mark.parametrize("rng", RANGES)
def test_rpm_to_mA_boundaries(rng):
    s = RANGES[rng]
    z, span = s.zero_mA, sig.FULL_SCALE_mA - s.zero_mA
    db = s.deadband_rpm
    got = sig.rpm_to_mA(np.array([-500.0, -FS * 3, 0.0, db * 0.99, db, FS / 2, FS, FS * 1.5]), FS, s)
    np.testing.assert_allclose(got, [z, z, z, z, z + span * db / FS, z + span / 2, 20.0, 20.0], rtol=0, atol=1e-12)
    # Without the deadband a small command is sent as it is.
    assert sig.rpm_to_mA(np.array(db * 0.5), FS, s, deadband=False) == pytest.approx(z + span * db * 0.5 / FS)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(sig.ScalingError, match=r"^speed command contains NaN or infinite values$"):
            sig.rpm_to_mA(np.array([100.0, bad]), FS, s)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(min_value=-1e4, max_value=1e4, allow_nan=False), db=st.floats(min_value=0.0, max_value=500.0))
def test_deadband_zeroes_exactly_the_commands_below_it(x, db):
    out = float(sig.apply_deadband(x, db))
    assert out == (0.0 if abs(x) < db else x)


def test_deadband_edge_is_kept_and_sign_kept():
    np.testing.assert_array_equal(sig.apply_deadband(np.array([-50.0, -49.9, 49.9, 50.0, 51.0]), 50.0),
                                  [-50.0, 0.0, 0.0, 50.0, 51.0])


@pytest.mark.parametrize("rng", RANGES)
@settings(max_examples=200, deadline=None)
@given(v=st.floats(min_value=0.0, max_value=1.0))
def test_mA_to_rpm_inverts_rpm_to_mA_inside_the_range(rng, v):
    s = RANGES[rng]
    rpm = s.deadband_rpm + v * (FS - s.deadband_rpm)
    back = float(sig.mA_to_rpm(sig.rpm_to_mA(np.array(rpm), FS, s), FS, s))
    assert back == pytest.approx(rpm, rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("rng", RANGES)
def test_mA_to_rpm_clips_below_zero_and_above_full_scale(rng):
    s = RANGES[rng]
    z = s.zero_mA
    np.testing.assert_allclose(sig.mA_to_rpm(np.array([-5.0, z - 0.5, z, (z + 20) / 2, 20.0, 24.0]), FS, s),
                               [0.0, 0.0, 0.0, FS / 2, FS, FS], rtol=0, atol=1e-9)


@pytest.mark.parametrize("rng", RANGES)
@settings(max_examples=200, deadline=None)
@given(a=st.floats(min_value=-10.0, max_value=30.0), b=st.floats(min_value=-10.0, max_value=30.0))
def test_counts_stay_in_range_monotonic_and_invert_within_one_count(rng, a, b):
    s = RANGES[rng]
    lo, hi = sorted((a, b))
    c = sig.mA_to_counts(np.array([lo, hi]), s)
    assert c.dtype == np.int64
    assert 0 <= c[0] <= c[1] <= s.counts_full_scale
    inside = min(max(hi, s.zero_mA), 20.0)
    back = float(sig.counts_to_mA(sig.mA_to_counts(np.array(inside), s), s))
    assert abs(back - inside) <= (20.0 - s.zero_mA) / s.counts_full_scale / 2 + 1e-12


@pytest.mark.parametrize("rng", RANGES)
def test_counts_boundaries(rng):
    s = RANGES[rng]
    z, full = s.zero_mA, s.counts_full_scale
    np.testing.assert_array_equal(sig.mA_to_counts(np.array([z - 1.0, z, (z + 20.0) / 2, 20.0, 22.0]), s),
                                  [0, 0, round(full / 2), full, full])
    np.testing.assert_allclose(sig.counts_to_mA(np.array([0, full // 2, full]), s),
                               [z, z + (20.0 - z) * (full // 2) / full, 20.0])


def test_uA_for_a_register_scalar_and_array():
    assert sig.mA_to_uA(12.3456) == 12346 and isinstance(sig.mA_to_uA(12.3456), int)
    assert sig.mA_to_uA(0) == 0 and sig.mA_to_uA(65.535) == 65535 and sig.mA_to_uA(4) == 4000
    arr = sig.mA_to_uA(np.array([0.0, 4.0, 20.0, 65.535]))
    assert arr.dtype == np.int64 and arr.tolist() == [0, 4000, 20000, 65535]
    for bad in (-0.001, 65.536, math.nan, math.inf):
        with pytest.raises(sig.ScalingError, match="uint16"):
            sig.mA_to_uA(bad)
        with pytest.raises(sig.ScalingError, match="uint16"):
            sig.mA_to_uA(np.array([1.0, bad]))
    np.testing.assert_allclose(sig.uA_to_mA(np.array([0, 4000, 65535])), [0.0, 4.0, 65.535])
    assert float(sig.uA_to_mA(20000)) == 20.0


@settings(max_examples=200, deadline=None)
@given(ma=st.floats(min_value=0.0, max_value=65.535))
def test_uA_round_trip_within_half_a_microamp(ma):
    assert abs(float(sig.uA_to_mA(sig.mA_to_uA(ma))) - ma) <= 0.0005 + 1e-12


def test_ne43_bands_4_20_and_none_for_0_20():
    s = RANGES["4-20mA"]
    lo_f, hi_f = s.ne43_fault_mA
    lo_ok, hi_ok = s.ne43_valid_mA
    cases = [(lo_f - 0.01, sig.NE43_WIRE_BREAK), (lo_f, sig.NE43_OUT_OF_RANGE), (lo_ok - 0.01, sig.NE43_OUT_OF_RANGE),
             (lo_ok, sig.NE43_OK), (12.0, sig.NE43_OK), (hi_ok, sig.NE43_OK), (hi_ok + 0.01, sig.NE43_OUT_OF_RANGE),
             (hi_f, sig.NE43_OUT_OF_RANGE), (hi_f + 0.01, sig.NE43_SHORT), (0.0, sig.NE43_WIRE_BREAK)]
    assert [sig.ne43_state(c, s) for c, _ in cases] == [want for _, want in cases]
    assert {sig.ne43_state(c, RANGES["0-20mA"]) for c in (0.0, 2.0, 12.0, 25.0)} == {sig.NE43_OK}


def test_full_scale_per_drive():
    assert sig.full_scale_rpm(BASE, "hoist") == BASE.hoist_full_scale_rpm
    assert sig.full_scale_rpm(BASE, "crowd") == BASE.crowd_full_scale_rpm
    with pytest.raises(sig.ScalingError, match="unknown drive 'swing'"):
        sig.full_scale_rpm(BASE, "swing")
