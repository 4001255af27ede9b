"""The signal metrics of a comparison on signals whose answer is known: the lag in seconds and
its sign (whole and fractional samples, the edges of the search window, fits too poor to count),
planned against actual aligned on a known plan, RMSE / RMSE % / largest error / R², and the same
figures from columns spilled to disk and read in small blocks (every block boundary crossed,
never a whole column read into memory).

Small synthetic arrays only (no FMU, no recording file): these tests guard `logs/compare.py`
under mutation testing, where they run once per mutant."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from scipy import signal as sps

from logs import columns, compare
from logs.compare import align, lag_s, r_squared, rmse, signal_stats

DT = 0.01
BLOCK = 16  # samples per block read back in the spilled tests: every case below crosses several


@pytest.fixture
def small_blocks(monkeypatch, block_spill):
    """block_spill (a column read whole raises), blocks of BLOCK samples and FFT blocks of 8."""
    monkeypatch.setattr(columns, "BLOCK", BLOCK)
    monkeypatch.setattr(compare, "CORRELATE_BLOCK", 8)
    return block_spill


def spilled(spill, *arrays):
    out = []
    for i, values in enumerate(arrays):
        col = spill.column(f"c{i}")
        col.extend(np.asarray(values, dtype=float))
        out.append(col)
    return out


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def smooth(t):
    return 1200 * np.sin(np.pi * t / t[-1]) ** 2 + 50 * np.sin(7 * t)


def delayed(t, y, delay_s):
    return np.interp(t - delay_s, t, y)


# -- lag: sign, whole and fractional samples ----------------------------------------------------
def test_the_lag_is_the_delay_in_seconds_positive_when_the_actual_is_later():
    t = np.arange(0.0, 4.0, DT)
    p = smooth(t)
    for samples in (0.25, 0.5, 0.75, 3.4):  # the parabola through the peak finds the fraction
        assert lag_s(t, p, delayed(t, p, samples * DT)) == pytest.approx(samples * DT, abs=0.05 * DT)
        assert lag_s(t, p, delayed(t, p, -samples * DT)) == pytest.approx(-samples * DT, abs=0.05 * DT)
    # The unit of the signals does not matter (a force in MN, a speed in krpm)
    a = 0.9 * delayed(t, p, 0.033) + 7.0
    assert lag_s(t, p * 1e-4, a * 1e-4) == pytest.approx(lag_s(t, p, a), rel=1e-9)
    assert lag_s(t, p * 1e-4, a * 1e-4) == pytest.approx(0.033, abs=0.05 * DT)


@pytest.mark.parametrize(("seed", "neighbours"), [(4, "neither"), (25, "right only"), (6, "left only")])
def test_a_white_noise_plan_gives_the_whole_sample_delay_exactly(seed, neighbours):
    """White noise correlates only at the true delay: a neighbouring lag with no positive
    correlation cannot be interpolated, and the lag is the whole number of samples. The seeds
    give each case (which neighbour of the peak correlates positively)."""
    n = 60
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    p = rng.normal(0.0, 1.0, n)
    a = np.concatenate([rng.normal(0.0, 1.0, 3), p[:-3]])
    assert lag_s(t, p, a, max_lag_s=0.1) == pytest.approx(0.03, abs=1e-12), neighbours


def test_eight_samples_are_enough_for_a_lag_seven_are_not():
    t = np.arange(8) * DT
    p = np.array([0.0, 1, 4, 9, 16, 25, 36, 49])
    assert lag_s(t, p, np.roll(p, 1)) == pytest.approx(DT, abs=1e-3 * DT)
    assert lag_s(t, p, np.roll(p, -1)) == pytest.approx(-DT, abs=1e-3 * DT)
    assert math.isnan(lag_s(t[:7], p[:7], np.roll(p, 1)[:7]))


def test_only_a_positive_correlation_is_a_fit():
    """The fit actual ≈ g·planned + b needs g > 0: a lag whose correlation is exactly zero (small
    integer signals, counts) is no candidate, neither as the peak nor as its neighbour."""
    t = np.arange(8) * DT
    p = np.array([-1.0, 0, 1, 1, 2, -2, -2, -1])
    a = np.array([-2.0, 1, 0, 2, -1, -1, -1, -1])
    assert lag_s(t, p, a) == pytest.approx(-DT, abs=1e-12)
    p = np.array([2.0, 1, -1, -2, -2, 1, -2, 0])
    a = np.array([2.0, 2, -1, -2, 0, 2, 1, -2])
    assert lag_s(t, p, a) == 0.0


def test_a_plan_of_unit_norm_is_measured_like_any_other():
    t = np.arange(8) * DT
    p = np.array([0.0, 1, 4, 9, 16, 25, 36, 49])
    core = p[2:6] - p[2:6].mean()
    unit = p / math.sqrt(float(np.dot(core, core)))  # the slid core has a norm of exactly 1
    c = unit[2:6] - unit[2:6].mean()
    assert float(np.sqrt(np.dot(c, c))) == 1.0
    assert lag_s(t, unit, np.roll(unit, 1)) == pytest.approx(DT, abs=1e-3 * DT)


# -- lag: the search window and fits too poor to count ----------------------------------------
def test_the_window_is_max_lag_s_and_at_most_a_quarter_of_the_run():
    t = np.arange(0.0, 4.0, DT)
    p = smooth(t)
    late = delayed(t, p, 1.2 * DT)
    assert math.isnan(lag_s(t, p, late, max_lag_s=DT))  # one cycle each way: its best is on the edge
    assert lag_s(t, p, late, max_lag_s=2 * DT) == pytest.approx(1.2 * DT, abs=0.05 * DT)
    # one sample inside either edge of the window the fraction is still found
    for samples in (2.3, -2.3):
        assert lag_s(t, p, delayed(t, p, samples * DT), max_lag_s=3 * DT) == pytest.approx(samples * DT, abs=0.05 * DT)
    # beyond the window on the early side as on the late side
    assert math.isnan(lag_s(t, p, delayed(t, p, -0.3), max_lag_s=0.2))
    assert lag_s(t, p, delayed(t, p, -0.3), max_lag_s=0.4) == pytest.approx(-0.3, abs=0.05 * DT)
    # 40 samples: a quarter is 10, so a delay of 9 samples is inside whatever max_lag_s says
    # and 11 is not; the last sample at 38.6 steps still counts as a grid point of its own.
    t40 = np.append(np.arange(39) * DT, 38.6 * DT)
    q = np.sin(2 * np.pi * t40 / 0.23) + np.sin(2 * np.pi * t40 / 0.61)
    assert lag_s(t40, q, np.interp(t40 - 9 * DT, t40, q, left=q[0]), max_lag_s=1.0) == pytest.approx(9 * DT, abs=0.1 * DT)
    assert math.isnan(lag_s(t40, q, np.interp(t40 - 11 * DT, t40, q, left=q[0]), max_lag_s=1.0))


def test_the_default_window_is_two_seconds():
    t = np.arange(0.0, 12.0, 0.1)
    p = smooth(t)
    late = delayed(t, p, 2.5)
    assert math.isnan(lag_s(t, p, late))
    assert lag_s(t, p, late, max_lag_s=3.0) == pytest.approx(2.5, abs=0.005)


def test_no_lag_without_a_fit_a_still_actual_an_inverted_one_or_a_clock_that_stands():
    t = np.arange(60) * DT
    p = np.random.default_rng(0).normal(0.0, 1.0, 60)
    assert math.isnan(lag_s(t, p, np.full(60, 3.0)))  # the actual does not move
    assert math.isnan(lag_s(t, p, -np.roll(p, 2)))  # no positive correlation at any lag
    assert math.isnan(lag_s(np.repeat(t[:30], 2), np.repeat(p[:30], 2), np.repeat(p[:30], 2)))  # median step 0
    assert math.isnan(lag_s(t, np.full(60, 5.0), p))  # a flat plan
    # still over the one window compared at the best lag (the plan's rounding aside)
    q = np.random.default_rng(1).normal(0.0, 1.0, 10)
    assert math.isnan(lag_s(t[:10], q, np.array([5.0, 3, 3, 3, 3, 3, 3, 3, 3, 9]), max_lag_s=DT))


def test_a_shifted_plan_must_explain_half_the_actual_variance(monkeypatch):
    """MIN_LAG_FIT_R2 is a lower bound that the fit's R² itself meets: the lag is measured at
    exactly the threshold and not measured just above it."""
    t = np.arange(0.0, 4.0, DT)
    p = smooth(t)
    a = delayed(t, p, 0.05) + np.random.default_rng(1).normal(0.0, 170.0, len(t))
    seen = {}
    best = compare._best_lag

    def spy(num, s1, s2, norm_p, m, k, dt, straight):
        i = int(np.argmax(np.where(num > 0, -((s2 - s1 * s1 / m) - num * num / (norm_p * norm_p)), -np.inf)))
        ss_tot = s2[i] - s1[i] * s1[i] / m
        seen["r2"] = num[i] * num[i] / (norm_p * norm_p * ss_tot)
        return best(num, s1, s2, norm_p, m, k, dt, straight)

    monkeypatch.setattr(compare, "_best_lag", spy)
    found = lag_s(t, p, a)
    r2 = float(seen["r2"])
    assert 0.5 < r2 < 0.95 and found == pytest.approx(0.05, abs=2 * DT)
    monkeypatch.setattr(compare, "MIN_LAG_FIT_R2", r2)
    assert lag_s(t, p, a) == found
    monkeypatch.setattr(compare, "MIN_LAG_FIT_R2", math.nextafter(r2, 1.0))
    assert math.isnan(lag_s(t, p, a))


# -- the correlation over blocks ----------------------------------------------------------------
def test_the_correlation_is_computed_over_blocks_of_the_plan_only_when_it_is_long(monkeypatch):
    """Up to 4 blocks of plan the correlation is one call; beyond, one call per block of at most
    CORRELATE_BLOCK samples (an hour at 1 kHz needs no FFT the length of the run), and the
    blocks add up to the same correlation."""
    monkeypatch.setattr(compare, "CORRELATE_BLOCK", 8)
    calls = []
    real = sps.correlate

    def correlate(x, y, mode, method="auto"):
        calls.append(len(y))
        return real(x, y, mode=mode, method=method)

    monkeypatch.setattr(compare.sps, "correlate", correlate)
    rng = np.random.default_rng(2)
    for m, blocks in ((32, [32]), (33, [8, 8, 8, 8, 1]), (45, [8, 8, 8, 8, 8, 5])):
        a, core = rng.normal(0, 1, m + 6), rng.normal(0, 1, m)
        calls.clear()
        got = compare._sliding_dot(a, core)
        assert calls == blocks, m
        np.testing.assert_allclose(got, np.correlate(a, core, mode="valid"), rtol=1e-12, atol=1e-12)


def test_the_spilled_correlation_reads_blocks(small_blocks):
    rng = np.random.default_rng(3)
    for m in (20, 45):
        a, core = rng.normal(0, 1, m + 9), rng.normal(0, 1, m)
        want = np.correlate(a, core, mode="valid")
        sa, score = spilled(small_blocks, a, core)
        for args in ((sa, core), (a, score), (sa, score)):
            np.testing.assert_allclose(compare._sliding_dot(*args), want, rtol=1e-12, atol=1e-12)


# -- alignment ----------------------------------------------------------------------------------
# A plan y = 10 t recorded out of order (the first sample is still the earliest), with a sample
# whose value is NaN and one whose time is NaN; feedback outside the plan's span, on its ends,
# and with NaN.
T_PLAN = np.array([0.0, 3.0, 1.0, 2.5, 4.0, np.nan, 2.0])
Y_PLAN = np.array([0.0, 30.0, 10.0, np.nan, 40.0, 99.0, 20.0])
T_ACT = np.array([-0.5, 0.0, 0.5, 2.5, 2.75, 4.0, 4.5, np.nan, 1.5])
Y_ACT = np.array([1.0, 2.0, 3.0, 4.0, np.nan, 6.0, 7.0, 8.0, 9.0])


def test_align_reads_the_plan_in_time_order_at_the_feedback_times_within_its_span():
    t, p, a = align(T_PLAN, Y_PLAN, T_ACT, Y_ACT)
    np.testing.assert_array_equal(t, [0.0, 0.5, 2.5, 4.0, 1.5])
    np.testing.assert_allclose(p, [0.0, 5.0, 25.0, 40.0, 15.0])
    np.testing.assert_array_equal(a, [2.0, 3.0, 4.0, 6.0, 9.0])
    # integer samples (counts, whole seconds) come out as floats
    out = align(np.array([0, 1, 2]), np.array([0, 10, 20]), np.array([0, 1, 2]), np.array([1, 2, 3]))
    assert [x.dtype for x in out] == [np.float64] * 3
    # two finite plan samples are enough; one is not
    t, p, _ = align(np.array([0.0, np.nan, 1.0]), np.array([0.0, 5.0, 10.0]), np.array([0.5]), np.array([1.0]))
    assert list(p) == [5.0]
    for out in (align(np.array([0.0, 1.0]), np.array([np.nan, 10.0]), T_ACT, Y_ACT), align([], [], T_ACT, Y_ACT)):
        assert [len(x) for x in out] == [0, 0, 0]


def test_a_plan_that_steps_at_a_repeated_time_keeps_its_recorded_order_when_sorted():
    """A plan may hold one time twice (a step); sorting it must keep the value recorded first
    first (a stable sort), or the step moves."""
    rng = np.random.default_rng(4)
    t = np.repeat(np.arange(20.0), 2)
    y = np.arange(40.0)  # at each time the lower value was recorded first
    pairs = rng.permutation(20)  # out of time order, each time's two samples in recorded order
    t_rec = np.concatenate([t[2 * i : 2 * i + 2] for i in pairs])
    y_rec = np.concatenate([y[2 * i : 2 * i + 2] for i in pairs])
    x = np.arange(0.25, 19.0, 0.5)
    _, p, _ = align(t_rec, y_rec, x, np.zeros_like(x))
    np.testing.assert_array_equal(p, np.interp(x, t, y))


# -- RMSE, R², signal stats ---------------------------------------------------------------------
def test_rmse_and_r2_of_too_few_samples_are_not_numbers():
    assert math.isnan(rmse(np.empty(0), np.empty(0)))
    assert math.isnan(r_squared(np.array([1.0]), np.array([2.0])))
    assert math.isnan(r_squared(np.array([1.0, 2.0]), np.array([3.0, 3.0])))  # the actual does not vary
    assert r_squared(np.array([1.0, 2.0]), np.array([1.0, 3.0])) == pytest.approx(0.5)


def test_signal_stats_in_percent_of_the_planned_peak_anywhere_in_the_plan():
    # the largest |plan| (-50) lies outside the feedback's span: still the reference of the %
    t_plan = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    y_plan = np.array([-50.0, 10.0, 20.0, 10.0, 0.0])
    t_act = np.array([1.0, 1.5, 2.0, 3.0])
    y_act = np.array([12.0, 14.0, 21.0, 10.0])
    st = signal_stats(t_plan, y_plan, t_act, y_act)
    assert st.samples == 4 and st.rmse == pytest.approx(math.sqrt((4 + 1 + 1 + 0) / 4))
    assert st.rmse_pct == pytest.approx(100 * st.rmse / 50) and st.max_error == pytest.approx(2.0)
    assert st.r2 == pytest.approx(1 - 6 / np.sum((y_act - y_act.mean()) ** 2)) and math.isnan(st.lag_s)
    # a plan of zeros has no percentage; a small one has
    assert math.isnan(signal_stats(t_plan, 0 * y_plan, t_act, y_act).rmse_pct)
    assert signal_stats(t_plan, y_plan / 100, t_act, y_act / 100).rmse_pct == pytest.approx(st.rmse_pct)
    # one sample compared: its figures, no R² and no lag
    one = signal_stats(t_plan, y_plan, np.array([1.5]), np.array([16.0]))
    assert (one.samples, one.rmse, one.max_error) == (1, 1.0, 1.0) and math.isnan(one.r2) and math.isnan(one.lag_s)
    none = signal_stats(t_plan, y_plan, np.array([5.0, 6.0]), np.array([1.0, 2.0]))
    assert none.samples == 0
    assert all(math.isnan(getattr(none, k)) for k in ("rmse", "rmse_pct", "max_error", "lag_s", "r2"))


def test_signal_stats_pass_the_lag_window_on():
    t = np.arange(0.0, 12.0, 0.1)
    p = smooth(t)
    assert math.isnan(signal_stats(t, p, t, delayed(t, p, 2.5)).lag_s)
    assert signal_stats(t, p, t, delayed(t, p, 2.5), max_lag_s=3.0).lag_s == pytest.approx(2.5, abs=0.005)


# -- the same figures from spilled columns ------------------------------------------------------
def _stats_cases():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 1.2, DT)
    p = smooth(t)
    noisy = delayed(t, p, 0.023) * 0.95 + rng.normal(0, 5, len(t))
    yield "delayed", t, p, t + 0.002, noisy
    gaps = noisy.copy()
    gaps[[3, 16, 17, 40]] = np.nan
    plan = p.copy()
    plan[:BLOCK] = np.nan  # a whole block of plan without a finite value
    yield "gaps", t, plan, t, gaps
    order = rng.permutation(len(t))
    yield "shuffled", t[order], p[order], t, noisy
    swap = np.arange(len(t))
    swap[[BLOCK - 1, BLOCK]] = swap[[BLOCK, BLOCK - 1]]  # out of order only across a block boundary
    yield "boundary", t[swap], p[swap], t, noisy
    yield "zero plan", t, 0 * p, t, noisy
    yield "one sample", t, p, np.array([0.5]), np.array([3.0])
    yield "no overlap", t, p, t + 5.0, noisy
    yield "still", t, p, t, np.full(len(t), 4.0)
    yield "one plan sample", np.array([0.1]), np.array([3.0]), t, noisy
    yield "two plan samples", np.array([0.1, 0.9]), np.array([3.0, 5.0]), t, noisy
    yield "two samples", t, p, np.array([0.5, 0.7]), np.array([3.0, 4.0])
    yield "small plan", t, p / 10000, t, noisy / 10000  # a peak below 1
    pairs = rng.permutation(20)  # a plan that steps at repeated times, out of time order
    t_step = np.concatenate([[2.0 * i * DT, 2.0 * i * DT] for i in pairs])
    y_step = np.concatenate([[2.0 * i, 2.0 * i + 1] for i in pairs])
    yield "steps", t_step, y_step, t, noisy / 100
    tl = np.arange(0.0, 12.0, 0.1)
    yield "late", tl, smooth(tl), tl, delayed(tl, smooth(tl), 2.5)


@pytest.mark.parametrize("case", list(_stats_cases()), ids=lambda c: c[0])
def test_spilled_columns_give_the_figures_of_the_arrays(small_blocks, case):
    name, *arrays = case
    for max_lag_s in (2.0, 3.0):
        want = signal_stats(*arrays, max_lag_s=max_lag_s)
        for spill_only in (None, 0, 1, 2, 3):  # all four spilled, or one of them
            cols = spilled(small_blocks, *arrays)
            args = cols if spill_only is None else [c if i == spill_only else x
                                                   for i, (c, x) in enumerate(zip(cols, arrays))]
            got = signal_stats(*args, max_lag_s=max_lag_s)
            assert got.samples == want.samples, (name, spill_only)
            for k in ("rmse", "rmse_pct", "max_error", "lag_s", "r2"):
                assert same(getattr(got, k), getattr(want, k)), (name, spill_only, k, getattr(got, k), getattr(want, k))
    want_t, want_p, want_a = align(*arrays)
    for spill_only in (None, 0, 1, 2, 3):
        cols = spilled(small_blocks, *arrays)
        args = cols if spill_only is None else [c if i == spill_only else x for i, (c, x) in enumerate(zip(cols, arrays))]
        out = align(*args)
        if len(want_t):
            assert all(columns.is_spilled(x) for x in out), "spilled columns in, spilled columns out"
        for got, want in zip(out, (want_t, want_p, want_a)):
            np.testing.assert_array_equal(got[0 : len(got)], want)
        if len(want_t):
            assert rmse(out[1], out[2]) == pytest.approx(rmse(want_p, want_a), rel=1e-12)
            assert rmse(out[1], want_a) == pytest.approx(rmse(want_p, want_a), rel=1e-12)
            assert rmse(want_p, out[2]) == pytest.approx(rmse(want_p, want_a), rel=1e-12)
            for max_lag_s in (2.0, 3.0):
                want_lag = lag_s(want_t, want_p, want_a, max_lag_s)
                for which in range(3):
                    mixed = [out[i] if i == which else x for i, x in enumerate((want_t, want_p, want_a))]
                    assert same(lag_s(*mixed, max_lag_s), want_lag), (name, which)
                assert same(lag_s(*out, max_lag_s), want_lag)


def test_a_plan_out_of_time_order_is_sorted_with_a_warning_when_spilled(small_blocks, caplog):
    cols = spilled(small_blocks, T_PLAN, Y_PLAN, T_ACT, Y_ACT)
    with caplog.at_level(logging.WARNING, logger="logs.compare"):
        t, p, a = align(*cols)
    assert caplog.messages == ["the plan's t_s is not in time order: sorting it in memory"]
    np.testing.assert_allclose(p[0 : len(p)], [0.0, 5.0, 25.0, 40.0, 15.0])
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="logs.compare"):
        t = np.arange(40.0)
        t[BLOCK] = t[BLOCK - 1]  # a step: one time twice, on either side of a block boundary
        t[5] = t[4]
        align(*spilled(small_blocks, t, np.arange(40.0), np.arange(40.0), np.arange(40.0)))
    assert caplog.text == ""


@pytest.mark.parametrize("case", ["integer", "unit norm", "jittered end", "window", "noise"])
def test_spilled_lag_is_the_lag_of_the_arrays(small_blocks, case):
    if case == "integer":
        t = np.arange(8) * DT
        p = np.array([0.0, 1, 4, 9, 16, 25, 36, 49])
        args, kw = (t, p, np.roll(p, 1)), {}
    elif case == "unit norm":
        t = np.arange(8) * DT
        p = np.array([0.0, 1, 4, 9, 16, 25, 36, 49])
        core = p[2:6] - p[2:6].mean()
        p = p / math.sqrt(float(np.dot(core, core)))
        args, kw = (t, p, np.roll(p, 1)), {}
    elif case == "jittered end":
        t = np.append(np.arange(39) * DT, 38.6 * DT)
        q = np.sin(2 * np.pi * t / 0.23) + np.sin(2 * np.pi * t / 0.61)
        args, kw = (t, q, np.interp(t - 9 * DT, t, q, left=q[0])), {"max_lag_s": 1.0}
    elif case == "window":
        t = np.arange(0.0, 4.0, DT)
        args, kw = (t, smooth(t), delayed(t, smooth(t), 1.2 * DT)), {"max_lag_s": 2 * DT}
    else:
        t = np.arange(60) * DT
        rng = np.random.default_rng(6)
        p = rng.normal(0.0, 1.0, 60)
        args, kw = (t, p, np.concatenate([rng.normal(0.0, 1.0, 3), p[:-3]])), {"max_lag_s": 0.1}
    want = lag_s(*args, **kw)
    assert math.isfinite(want)
    if case == "window":  # one cycle each way: the best is on the edge
        assert math.isnan(lag_s(*spilled(small_blocks, *args), max_lag_s=DT))
    assert same(lag_s(*spilled(small_blocks, *args), **kw), want)
    assert math.isnan(lag_s(*spilled(small_blocks, *(x[:7] for x in args)), **kw))
    assert math.isnan(lag_s(*spilled(small_blocks, np.repeat(t[:30], 2), np.repeat(args[1][:30], 2),
                                     np.repeat(args[1][:30], 2))))


def test_energy_integrals_of_a_spilled_clock_or_power(small_blocks):
    t = np.arange(0.0, 1.0, DT)
    power = 100 + 50 * np.sin(7 * t)
    power[[5, 40]] = np.nan
    st, sp = spilled(small_blocks, t, power)
    for t_end in (None, 0.333):
        want = compare._integral_J(t, power, t_end)
        for args in ((st, power), (t, sp), (st, sp)):
            got = compare._integral_J(*args, t_end)
            assert got[0] == pytest.approx(want[0]) and got[1] == pytest.approx(want[1], rel=1e-12)


# -- a straight plan: a shift is an offset ------------------------------------------------------
def test_the_lag_of_a_straight_plan_is_not_measured(small_blocks):
    """A ramp shifted is the same ramp with an offset, which the fit absorbs: every lag fits it
    alike and the best one is the noise's (-1.92 s here for a 0.1 s delay). Not a measurement:
    N/A in memory and spilled. A little curvature makes it measurable again (the failing case
    of a check that refused too much)."""
    t = np.arange(0.0, 10.0, DT)
    rng = np.random.default_rng(1)
    ramp = 10.0 * t
    actual = delayed(t, ramp, 0.1) + rng.normal(0.0, 0.5, len(t))
    assert math.isnan(lag_s(t, ramp, actual))
    assert math.isnan(lag_s(*spilled(small_blocks, t, ramp, actual)))
    bowed = ramp + 2.0 * np.sin(np.pi * t / 5.0) ** 2 * 10.0  # 8 % of the variance off the line
    actual = delayed(t, bowed, 0.1) + rng.normal(0.0, 0.5, len(t))
    assert lag_s(t, bowed, actual) == pytest.approx(0.1, abs=DT)
    assert same(lag_s(*spilled(small_blocks, t, bowed, actual)), lag_s(t, bowed, actual))


def test_straight_share_is_the_line_s_share_of_the_window_variance():
    m = 101
    i = np.arange(m, dtype=float)
    line = i - i.mean()
    w = line * line - np.mean(line * line)  # mean-free and orthogonal to the line
    for a, b in ((1.0, 0.0), (3.0, 0.01), (0.5, 0.02), (0.0, 1.0)):
        core = a * line + b * w
        want = a * a * float(line @ line) / float(core @ core)
        got = compare._straight_share(float(core @ i), m, math.sqrt(float(core @ core)))
        assert got == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_the_curved_part_must_carry_more_than_the_fit_leaves(monkeypatch):
    """The boundary: a lag is measured while the plan's departure from a line, scaled by the fit,
    explains more of the actual than the residual; a straight share a hair above the one where
    the two are equal refuses it, a hair below measures it."""
    t = np.arange(0.0, 10.0, DT)
    p = 10.0 * t + 2.0 * np.sin(np.pi * t / 5.0) ** 2 * 10.0
    a = delayed(t, p, 0.1) + np.random.default_rng(2).normal(0.0, 0.5, len(t))
    seen = {}
    best = compare._best_lag

    def spy(num, s1, s2, norm_p, m, k, dt, straight):
        resid = (s2 - s1 * s1 / m) - num * num / (norm_p * norm_p)
        i = int(np.argmin(np.where(num > 0, resid, np.inf)))
        seen.update(explained=num[i] * num[i] / (norm_p * norm_p), resid=resid[i], straight=straight)
        return best(num, s1, s2, norm_p, m, k, dt, straight)

    monkeypatch.setattr(compare, "_best_lag", spy)
    found = lag_s(t, p, a)
    assert found == pytest.approx(0.1, abs=DT) and 0.5 < seen["straight"] < 0.99
    edge = 1.0 - seen["resid"] / seen["explained"]  # the share at which curved part = residual
    assert seen["straight"] < edge < 1.0
    for share, measured in ((edge - 1e-9, True), (edge + 1e-9, False)):
        monkeypatch.setattr(compare, "_straight_share", lambda *args, s=share: s)
        assert math.isfinite(lag_s(t, p, a)) is measured, share
