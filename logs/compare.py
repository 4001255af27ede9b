"""Planned against actual: metrics of one run, limits -> PASS/FAIL, and runs against each other.

Alignment: the plan and the feedback share the run clock (`t_s` from the run start); the plan
is interpolated onto the feedback times over the span both cover. Nothing shifts the actual to
hide latency: a co-simulation answers one step late (outputs after a step reflect inputs set
before it), and the lag metric reports that as about one cycle.

Metrics per signal (hoist/crowd motor speed, hoist/crowd force): RMSE, RMSE in % of the planned
peak, largest error, lag by cross-correlation, R². Then fill factor and mechanical energy
E_h + E_c (Eq. 15-16) planned against actual, both on the load side (∫F·v dt), energy per volume
(J₃, Eq. 14); the motor-shaft and electrical energies beside them under their own names (no
limit: the plan has no losses to compare them with), timing (lateness
p50/p99/max, overruns), error events and completeness. A metric with a limit in `Comparison`
passes or fails; a limited metric whose data the recording lacks is reported as not evaluated
(`passed=None`), never as a pass.

A recording's columns may be arrays or columns spilled to disk (`read_recording(...,
spill=True)`, `logs.columns`): for spilled ones every metric is computed a block at a time
(running sums, the trapezoidal sum carried over block boundaries, exact percentiles), to the
figures of the arrays; memory then does not grow with the run's length.
"""

from __future__ import annotations

import logging
import math
import tomllib
from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sps

from logs import columns as cols
from logs.columns import Derived, Diff, Interpolated, is_spilled, pieces
from logs.limits import Comparison
from logs.reader import Recording
from planner.objective import J_PER_KWH, normalise

log = logging.getLogger(__name__)

SPEEDS = ("hoist_speed_rpm", "crowd_speed_rpm")
FORCES = ("hoist_force_N", "crowd_force_N")
SIGNALS = SPEEDS + FORCES


@dataclass(frozen=True)
class Metric:
    name: str
    value: float | None
    unit: str
    limit: float | None = None  # upper bound, or the required value when `bound` is "equal"
    passed: bool | None = None  # None: no limit, or the recording lacks the data
    note: str = ""
    bound: str = "max"  # "max": value <= limit; "equal": value must be the limit (a yes/no check)

    @property
    def checked(self) -> bool:
        return self.limit is not None

    @property
    def status(self) -> str:
        if self.limit is None:
            return "-"
        return {True: "PASS", False: "FAIL", None: "N/A"}[self.passed]

    def limit_text(self) -> str:
        if self.limit is None:
            return ""
        return f"{'=' if self.bound == 'equal' else '≤'} {self.limit:g}"

    def value_text(self) -> str:
        if self.value is None or (isinstance(self.value, float) and not math.isfinite(self.value)):
            return "n/a"
        v = float(self.value)
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.6g}"


@dataclass(frozen=True)
class RunComparison:
    metrics: list[Metric]
    passed: bool
    label: str = ""
    truncated: bool = False
    notes: list[str] = field(default_factory=list)

    def __getitem__(self, name: str) -> Metric:
        for m in self.metrics:
            if m.name == name:
                return m
        raise KeyError(name)

    def get(self, name: str) -> Metric | None:
        try:
            return self[name]
        except KeyError:
            return None

    @property
    def failures(self) -> list[Metric]:
        return [m for m in self.metrics if m.passed is False]

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "passed": self.passed,
            "truncated": self.truncated,
            "notes": list(self.notes),
            "metrics": [
                {"name": m.name, "value": _finite(m.value), "unit": m.unit, "limit": m.limit, "bound": m.bound,
                 "status": m.status, "passed": m.passed, "note": m.note}
                for m in self.metrics
            ],
        }


def _finite(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _check(name: str, value: float | None, unit: str, limit: float | None, note: str = "", *, absolute=False) -> Metric:
    if value is None or not math.isfinite(value):
        return Metric(name, None, unit, limit, None, note or "not in the recording")
    v = float(value)
    if limit is None:
        return Metric(name, v, unit, None, None, note)
    return Metric(name, v, unit, float(limit), bool((abs(v) if absolute else v) <= limit), note)


# -- signal metrics (arrays in, numbers out) ----------------------------------------------------
def align(t_plan: np.ndarray, y_plan: np.ndarray, t_act: np.ndarray, y_act: np.ndarray):
    """(t, planned, actual) at the feedback times that lie within the plan's span, the plan
    linearly interpolated onto them. Non-finite samples are dropped. Spilled columns in, spilled
    columns out (read a block at a time)."""
    if is_spilled(t_plan, y_plan, t_act, y_act):
        return _align_spilled(t_plan, y_plan, t_act, y_act)
    t_plan, y_plan = np.asarray(t_plan, float), np.asarray(y_plan, float)
    t_act, y_act = np.asarray(t_act, float), np.asarray(y_act, float)
    # Copies only where needed: on an hour at 1 kHz each copy is 29 MB.
    ok_p = np.isfinite(t_plan) & np.isfinite(y_plan)
    if not ok_p.all():
        t_plan, y_plan = t_plan[ok_p], y_plan[ok_p]
    del ok_p
    if len(t_plan) < 2:
        return np.empty(0), np.empty(0), np.empty(0)
    if np.any(t_plan[1:] < t_plan[:-1]):
        order = np.argsort(t_plan, kind="stable")
        t_plan, y_plan = t_plan[order], y_plan[order]
    ok = np.isfinite(t_act) & np.isfinite(y_act) & (t_act >= t_plan[0]) & (t_act <= t_plan[-1])
    if ok.all():
        return t_act, np.interp(t_act, t_plan, y_plan), y_act
    t = t_act[ok]
    return t, np.interp(t, t_plan, y_plan), y_act[ok]


def _align_spilled(t_plan, y_plan, t_act, y_act):
    """`align` a block at a time: the plan's finite samples are copied out in time order, then
    each block of the feedback is interpolated on the stretch of the plan that brackets it."""
    spill = cols.spill_dir_of(t_plan, y_plan, t_act, y_act)
    tp, yp = spill.column("plan t_s"), spill.column("plan value")
    last, ordered = -math.inf, True
    for tb, yb in pieces(t_plan, y_plan):
        ok = np.isfinite(tb) & np.isfinite(yb)
        tb, yb = tb[ok], yb[ok]
        if len(tb):
            ordered = ordered and tb[0] >= last and not np.any(tb[1:] < tb[:-1])
            last = tb[-1]
            tp.extend(tb)
            yp.extend(yb)
    if len(tp) < 2:
        return np.empty(0), np.empty(0), np.empty(0)
    if not ordered:  # not what the recorder writes: sorted in memory, as the whole-column align does
        log.warning("the plan's t_s is not in time order: sorting it in memory")
        t_all, y_all = tp[:], yp[:]
        tp.discard()
        yp.discard()
        order = np.argsort(t_all, kind="stable")
        tp, yp = cols.spill_blocks(spill, "plan t_s", [t_all[order]]), cols.spill_blocks(spill, "plan value", [y_all[order]])
        del t_all, y_all, order
    lo, hi = tp[0], tp[len(tp) - 1]
    plan = Interpolated(None, 0, tp, yp)
    t_out, p_out, a_out = spill.column("t_s"), spill.column("planned"), spill.column("actual")
    for tb, ab in pieces(t_act, y_act):
        ok = np.isfinite(tb) & np.isfinite(ab) & (tb >= lo) & (tb <= hi)
        t = tb[ok]
        if len(t):
            tw, yw = plan.window(float(t.min()), float(t.max()))
            t_out.extend(t)
            p_out.extend(np.interp(t, tw, yw))
            a_out.extend(ab[ok])
    tp.discard()
    yp.discard()
    return t_out, p_out, a_out


def rmse(planned: np.ndarray, actual: np.ndarray) -> float:
    if not len(planned):
        return math.nan
    if is_spilled(planned, actual):
        return math.sqrt(sum(float(np.dot(a - p, a - p)) for p, a in pieces(planned, actual)) / len(planned))
    return float(np.sqrt(np.mean((actual - planned) ** 2)))


def r_squared(planned: np.ndarray, actual: np.ndarray) -> float:
    """R² of the plan as a prediction of the actual: 1 - Σ(a-p)² / Σ(a-ā)² (Eq. 5's form)."""
    if len(actual) < 2:
        return math.nan
    ss_tot = float(np.sum((actual - actual.mean()) ** 2))
    if ss_tot == 0.0:
        return math.nan
    return 1.0 - float(np.sum((actual - planned) ** 2)) / ss_tot


# Share of the actual's variance the best shifted plan must explain for its shift to count as
# a lag (a correlation of 0.71); below it the lag is not measured (N/A), not guessed.
MIN_LAG_FIT_R2 = 0.5
def _straight_share(core_dot_index: float, m: int, norm_p: float) -> float:
    """Share of the mean-free plan window's variance (norm_p²) explained by a straight line in
    the sample index: (Σ core_i·i)² / (Σ(i - ī)² · Σ core_i²), with Σ(i - ī)² = m(m² - 1)/12
    (Σ core_i = 0, so Σ core_i·i = Σ core_i·(i - ī))."""
    return core_dot_index * core_dot_index / (m * (m * m - 1) / 12.0 * norm_p * norm_p)


def lag_s(t: np.ndarray, planned: np.ndarray, actual: np.ndarray, max_lag_s: float = 2.0) -> float:
    """Delay of `actual` behind `planned` (s, positive = actual later) by cross-correlation,
    searched within ±max_lag_s (at most a quarter of the run)
    and refined to a fraction of a sample by a parabola through the peak.

    Both are resampled onto a uniform grid at the median step. The planned series is trimmed by
    the largest lag at both ends and slid over the actual one (zero padding would bias the peak
    towards zero lag for signals that do not start and end at zero, such as forces); the
    correlation at each lag gives the residual of the best fit actual ≈ gain·planned + offset,
    and the lag with the smallest residual wins (robust to a gain error of the drive).
    NaN (not measured) when the best lag lies on the window's edge, the shifted plan explains
    less than MIN_LAG_FIT_R2 of the actual's variance, or the plan's departure from a straight
    line over the window explains less of the actual than the fit leaves unexplained (a ramp:
    its shift cannot be told from an offset)."""
    if len(t) < 8:
        return math.nan
    if is_spilled(t, planned, actual):
        return _lag_s_spilled(t, planned, actual, max_lag_s)
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        return math.nan
    grid = np.arange(t[0], t[-1] + dt / 2, dt)
    p = np.interp(grid, t, planned)
    a = np.interp(grid, t, actual)
    n = len(grid)
    k = max(1, min(int(round(max_lag_s / dt)), n // 4))
    core = p[k : n - k] - p[k : n - k].mean()
    m = len(core)
    norm_p = float(np.sqrt(np.dot(core, core)))
    if m < 4 or norm_p == 0.0:
        return math.nan
    straight = _straight_share(float(np.dot(core, np.arange(m))), m, norm_p)
    # Σ a[j+i]·core[i] for j = 0..2k (lag j - k); the mean of a cancels because Σcore = 0.
    num = _sliding_dot(a, core)
    # Σ a and Σ a² over each window a[j : j+m], j = 0..2k: the first window's sum, then what
    # enters and leaves as it slides (O(k) memory instead of two cumulative sums of the run).
    lags = 2 * k + 1
    enter, leave = a[m : m + lags - 1], a[: lags - 1]
    s1 = np.concatenate([[a[:m].sum()], enter - leave]).cumsum()
    s2 = np.concatenate([[np.dot(a[:m], a[:m])], enter * enter - leave * leave]).cumsum()
    return _best_lag(num, s1, s2, norm_p, m, k, dt, straight)


def _lag_s_spilled(t, planned, actual, max_lag_s: float) -> float:
    """`lag_s` a block at a time: the uniform grid is generated as np.arange would (start + i·step),
    the plan and the actual interpolated onto each block of it, and the sums the fit needs are
    added up over the blocks."""
    dt = cols.median(Diff(t))
    if not dt > 0:
        return math.nan
    t0, stop = t[0], t[len(t) - 1] + dt / 2
    n = max(0, math.ceil((stop - t0) / dt))  # np.arange's length
    step = (t0 + dt) - t0  # and the step its values are built with

    def grid(i0, i1):
        return t0 + np.arange(i0, i1) * step

    k = max(1, min(int(round(max_lag_s / dt)), n // 4))
    m = n - 2 * k
    if m < 4:
        return math.nan
    a = Interpolated(grid, n, t, actual)
    p_core = Interpolated(lambda i0, i1: grid(k + i0, k + i1), m, t, planned)
    mean_p = cols.total(p_core) / m
    core = Derived(lambda v: v - mean_p, p_core)
    norm_p = float(np.sqrt(cols.dot(core, core)))
    if norm_p == 0.0:
        return math.nan
    core_dot_index = sum(float(np.dot(core[i0:i1], np.arange(i0, i1))) for i0, i1 in cols.blocks(m))
    straight = _straight_share(core_dot_index, m, norm_p)
    num = _sliding_dot(a, core)
    lags = 2 * k + 1
    head = cols.Rows(a, 0, m)
    enter, leave = a[m : m + lags - 1], a[: lags - 1]
    s1 = np.concatenate([[cols.total(head)], enter - leave]).cumsum()
    s2 = np.concatenate([[cols.dot(head, head)], enter * enter - leave * leave]).cumsum()
    return _best_lag(num, s1, s2, norm_p, m, k, dt, straight)


def _best_lag(num, s1, s2, norm_p: float, m: int, k: int, dt: float, straight: float) -> float:
    """The lag of the smallest residual of the fit actual ≈ g·planned + b (see `lag_s`);
    straight: the share of the plan window's variance a straight line explains (`_straight_share`)."""
    # Residual of the best affine fit a ≈ g·core + b over each window, with g > 0. Its noise
    # part is the same at every lag; maximising the Pearson r instead would favour windows
    # that hold more signal variance.
    resid = (s2 - s1 * s1 / m) - num * num / (norm_p * norm_p)
    score = np.where(num > 0, -resid, -np.inf)
    i = int(np.argmax(score))
    if not np.isfinite(score[i]) or i in (0, len(score) - 1):
        # Best at the edge of the search window: no peak was found inside it (a signal that
        # barely moves, or a delay beyond the window). That is no measurement, not a lag.
        return math.nan
    ss_tot = s2[i] - s1[i] * s1[i] / m
    if not ss_tot > 0 or num[i] * num[i] / (norm_p * norm_p * ss_tot) < MIN_LAG_FIT_R2:
        # The shifted plan explains too little of the actual (noise around a still signal):
        # the peak is the noise's, not a delay.
        return math.nan
    if not num[i] * num[i] / (norm_p * norm_p) * (1.0 - straight) > resid[i]:
        # Only the plan's departure from a straight line tells one lag from another: shifted, a
        # line is the line plus an offset, which the fit absorbs. When that curved part carries
        # less of the actual than the fit leaves unexplained (a ramp with noise), every lag
        # fits alike and the best one is the noise's (-1.92 s for a ramp delayed by 0.1 s).
        return math.nan
    frac = 0.0
    if 0 < i < len(score) - 1 and np.isfinite(score[i - 1]) and np.isfinite(score[i + 1]):
        y0, y1, y2 = score[i - 1], score[i], score[i + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            frac = 0.5 * (y0 - y2) / den
    return float((i - k + frac) * dt)


CORRELATE_BLOCK = 1 << 16


def _sliding_dot(a: np.ndarray, core: np.ndarray) -> np.ndarray:
    """Σ_i a[j+i]·core[i] for j = 0 .. len(a) - len(core): the "valid" correlation, computed over
    blocks of `core` so that an hour at 1 kHz does not need FFTs the length of the run (the
    block sums are the same sum, regrouped)."""
    lags = len(a) - len(core) + 1
    if len(core) <= 4 * CORRELATE_BLOCK and not is_spilled(a, core):
        return sps.correlate(a, core, mode="valid", method="auto")
    num = np.zeros(lags)
    for b0 in range(0, len(core), CORRELATE_BLOCK):
        block = np.asarray(core[b0 : b0 + CORRELATE_BLOCK])
        num += sps.correlate(a[b0 : b0 + len(block) + lags - 1], block, mode="valid", method="fft")
    return num


@dataclass(frozen=True)
class SignalStats:
    rmse: float
    rmse_pct: float  # of the planned peak |value|
    max_error: float
    lag_s: float
    r2: float
    samples: int


def signal_stats(t_plan, y_plan, t_act, y_act, max_lag_s: float = 2.0) -> SignalStats:
    if is_spilled(t_plan, y_plan, t_act, y_act):
        return _signal_stats_spilled(t_plan, y_plan, t_act, y_act, max_lag_s)
    t, p, a = align(t_plan, y_plan, t_act, y_act)
    if len(t) == 0:
        return SignalStats(math.nan, math.nan, math.nan, math.nan, math.nan, 0)
    e = rmse(p, a)
    peak = float(np.max(np.abs(y_plan[np.isfinite(y_plan)]))) if np.any(np.isfinite(y_plan)) else 0.0
    return SignalStats(
        rmse=e,
        rmse_pct=100.0 * e / peak if peak > 0 else math.nan,
        max_error=float(np.max(np.abs(a - p))),
        lag_s=lag_s(t, p, a, max_lag_s),
        r2=r_squared(p, a),
        samples=len(t),
    )


def _signal_stats_spilled(t_plan, y_plan, t_act, y_act, max_lag_s: float) -> SignalStats:
    """`signal_stats` a block at a time: sums of squares, the largest error and the plan's peak
    are added up over the blocks; R² takes a second pass for Σ(a-ā)²."""
    t, p, a = align(t_plan, y_plan, t_act, y_act)
    n = len(t)
    if n == 0:
        return SignalStats(math.nan, math.nan, math.nan, math.nan, math.nan, 0)
    sse, max_err, sum_a = 0.0, 0.0, 0.0
    for pb, ab in pieces(p, a):
        e = ab - pb
        sse += float(np.dot(e, e))
        max_err = max(max_err, float(np.max(np.abs(e))))
        sum_a += float(np.sum(ab))
    e = math.sqrt(sse / n)
    ext = cols.nan_extrema(y_plan)
    peak = max(abs(ext[0]), abs(ext[1])) if ext else 0.0
    r2 = math.nan
    if n >= 2:
        mean_a = sum_a / n
        ss_tot = sum(float(np.sum((ab - mean_a) ** 2)) for (ab,) in pieces(a))
        r2 = 1.0 - sse / ss_tot if ss_tot != 0.0 else math.nan
    lag = lag_s(t, p, a, max_lag_s)
    for col in (t, p, a):
        col.discard()  # about 8 bytes per sample each, on disk
    return SignalStats(rmse=e, rmse_pct=100.0 * e / peak if peak > 0 else math.nan, max_error=max_err,
                       lag_s=lag, r2=r2, samples=n)


# -- recording helpers ------------------------------------------------------------------------
def _float(text) -> float | None:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _meta_float(rec: Recording, key: str) -> float | None:
    """A number from the plan metadata (`key`) or the run metadata (`key` or `plan_key`)."""
    for meta, k in ((rec.plan_meta, key), (rec.metadata, key), (rec.metadata, f"plan_{key}")):
        v = _float(meta.get(k))
        if v is not None:
            return v
    return None


def nominal_volume_m3(rec: Recording) -> float | None:
    """V_n from the run or plan metadata, else from an attached rig TOML ([limits] V_n_m3)."""
    for meta in (rec.metadata, rec.plan_meta):
        v = _float(meta.get("V_n_m3"))
        if v:
            return v
    for name, data in rec.attachments.items():
        if name.endswith(".toml"):
            try:
                v = _float(tomllib.loads(data.decode()).get("limits", {}).get("V_n_m3"))
            except (tomllib.TOMLDecodeError, UnicodeDecodeError, AttributeError, RecursionError):
                continue
            if v:
                return v
    return None


def _last_finite(x: np.ndarray | None) -> tuple[int, float] | None:
    if x is None or not len(x):
        return None
    return cols.last_finite(x)


def _actual_at_end(rec: Recording, name: str) -> tuple[float, float] | None:
    """(t_s, value) of the last finite feedback value of extra.NAME."""
    fb = rec.feedback
    hit = _last_finite(fb.get(f"extra.{name}"))
    if hit is None or "t_s" not in fb:
        return None
    return float(fb["t_s"][hit[0]]), hit[1]


def _planned_at(rec: Recording, name: str, t_s: float) -> float | None:
    plan = rec.plan
    if name in plan and "t_s" in plan and is_spilled(plan[name]):
        return cols.interp_at(plan["t_s"], plan[name], t_s)
    if name in plan and "t_s" in plan:
        ok = np.isfinite(plan[name]) & np.isfinite(plan["t_s"])
        if np.count_nonzero(ok) >= 2:
            return float(np.interp(t_s, plan["t_s"][ok], plan[name][ok]))
    return None


def fill_factors(rec: Recording) -> tuple[float | None, float | None]:
    """(planned, actual) fill factor V/V_n at the end of the recorded feedback."""
    vn = nominal_volume_m3(rec)
    end = _actual_at_end(rec, "fill_factor")
    actual = end[1] if end else None
    if end is None:
        vol = _actual_at_end(rec, "volume_m3")
        if vol and vn:
            end, actual = vol, vol[1] / vn
    planned = None
    if end is not None:
        planned = _planned_at(rec, "fill_factor", end[0])
        if planned is None and vn:
            v = _planned_at(rec, "volume_m3", end[0])
            planned = v / vn if v is not None else None
    if planned is None:
        planned = _meta_float(rec, "fill_factor")
    return planned, actual


def _integral_J(t, power_W, t_end: float | None = None) -> tuple[float, float] | None:
    """(t_end, ∫power dt up to t_end, or to the last sample) by the trapezoidal rule over the
    finite samples; None with fewer than two."""
    if is_spilled(t, power_W):
        return cols.cumulative_at(t, power_W, t_end)
    tc, e = _cumulative(t, power_W)
    if len(tc) < 2:
        return None
    return (t_end, float(np.interp(t_end, tc, e))) if t_end is not None else (float(tc[-1]), float(e[-1]))


def _product_sum(*pairs):
    """Σ x·y over the (x, y) column pairs, elementwise (a power from forces and speeds)."""
    flat = [c for pair in pairs for c in pair]
    if is_spilled(*flat):
        return Derived(lambda *v: sum(v[i] * v[i + 1] for i in range(0, len(v), 2)), *flat)
    return sum(x * y for x, y in pairs)


def _cumulative(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, ∫y dt) by the trapezoidal rule over the finite samples."""
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    if len(t) < 2:
        return t, np.zeros_like(t)
    return t, np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])


def _planned_energy_J(rec: Recording, t_end: float) -> float | None:
    """Planned E_h + E_c up to t_end: the plan's cumulative energy columns if it has them, else
    Eq. 15-16 from its columns, E_h = ∫F_h v_r dt and E_c = ∫F_c ṙ dt (trapezoidal)."""
    ph = _planned_at(rec, "hoist_energy_J", t_end)
    pc = _planned_at(rec, "crowd_energy_J", t_end)
    if ph is not None and pc is not None:
        return ph + pc
    plan = rec.plan
    need = ("t_s", "hoist_force_N", "rope_speed_m_s", "crowd_force_N", "handle_speed_m_s")
    if not all(k in plan for k in need):
        return None
    power_W = _product_sum((plan["hoist_force_N"], plan["rope_speed_m_s"]), (plan["crowd_force_N"], plan["handle_speed_m_s"]))
    end = _integral_J(plan["t_s"], power_W, t_end)
    return end[1] if end else None


def _drive_power_W(rec: Recording) -> np.ndarray | None:
    """Hoist + crowd power from the measured motor speeds and forces, for a PLC that publishes
    no energies: P = F · ω r / i per drive (ω the motor speed, r the drum or pinion radius, i the
    gear ratio, from the recording's rig). For the crowd this is the power at the pinion, which
    includes the swing-coupling term that Eq. 16's F_c ṙ leaves out (drives.crowd.theta_coupling)."""
    fb = rec.feedback
    names = ("hoist_speed_rpm", "hoist_force_N", "crowd_speed_rpm", "crowd_force_N")
    drives = _attached_rig(rec).get("drives", {})
    if not all(k in fb for k in names) or not all(d in drives for d in ("hoist", "crowd")):
        return None
    try:
        scale = [(2 * math.pi / 60) * float(drives[d]["radius_m"]) / float(drives[d]["gear_ratio"]) for d in ("hoist", "crowd")]
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None

    def power(h_rpm, h_N, c_rpm, c_N):
        total = np.zeros(len(h_rpm))
        for rpm, force_N, s in ((h_rpm, h_N, scale[0]), (c_rpm, c_N, scale[1])):
            total = total + force_N * (rpm * s)
        return total

    args = (fb["hoist_speed_rpm"], fb["hoist_force_N"], fb["crowd_speed_rpm"], fb["crowd_force_N"])
    return Derived(power, *args) if is_spilled(*args) else power(*args)


def _actual_energy_J(rec: Recording) -> tuple[float, float] | None:
    """(t_end, actual E_h + E_c) on the load side, the actual of Eq. 15-16: the plant's
    cumulative load-side energies (extra.hoist_energy_J, extra.crowd_energy_J), else ∫F·v dt from
    the recorded forces and the rope and handle speeds (extra.rope_speed_m_s,
    extra.handle_speed_m_s), else ∫F·v dt with v from the measured motor speeds (a PLC that
    publishes neither: `_drive_power_W`). Motor-shaft and electrical energies are never used
    here: they include the gears' and motors' losses the plan does not hold (`other_energies_J`)."""
    h = _actual_at_end(rec, "hoist_energy_J")
    c = _actual_at_end(rec, "crowd_energy_J")
    if h is not None and c is not None:
        return min(h[0], c[0]), h[1] + c[1]
    fb = rec.feedback
    need = ("t_s", "hoist_force_N", "crowd_force_N", "extra.rope_speed_m_s", "extra.handle_speed_m_s")
    if all(k in fb for k in need):
        power_W = _product_sum((fb["hoist_force_N"], fb["extra.rope_speed_m_s"]),
                               (fb["crowd_force_N"], fb["extra.handle_speed_m_s"]))
        end = _integral_J(fb["t_s"], power_W)
        if end:
            return end
    power_W = _drive_power_W(rec) if "t_s" in fb else None
    if power_W is not None:
        return _integral_J(fb["t_s"], power_W)
    return None


# Energies reported beside the load-side actual, each under its own name: (metric, the plant's
# cumulative outputs, else the power outputs to integrate).
OTHER_ENERGIES = (
    ("energy.motor_shaft_J", ("hoist_shaft_energy_J", "crowd_shaft_energy_J"), ("hoist_power_W", "crowd_power_W"),
     "∫T·ω dt at the motor shafts (load side + gear losses + the motors' kinetic energy)"),
    ("energy.electrical_J", ("hoist_electrical_energy_J", "crowd_electrical_energy_J"), None,
     "motor electrical input (shaft + copper and iron losses); Table 5's E_per is likely this"),
)


def other_energies_J(rec: Recording) -> dict[str, float]:
    """Motor-shaft and electrical energy at the end of the feedback, by metric name, for those
    the recording has."""
    out: dict[str, float] = {}
    fb = rec.feedback
    for metric, cumulative, powers, _note in OTHER_ENERGIES:
        ends = [_actual_at_end(rec, n) for n in cumulative]
        if all(e is not None for e in ends):
            out[metric] = sum(e[1] for e in ends)
        elif powers and all(f"extra.{p}" in fb for p in powers) and "t_s" in fb:
            p_cols = [fb[f"extra.{p}"] for p in powers]
            power_W = Derived(lambda *v: sum(v), *p_cols) if is_spilled(*p_cols) else sum(p_cols)
            end = _integral_J(fb["t_s"], power_W)
            if end:
                out[metric] = end[1]
    return out


def energies_J(rec: Recording) -> tuple[float | None, float | None]:
    """(planned, actual) load-side E_h + E_c (Eq. 15-16) up to the last feedback that has them;
    the plan is read at that same time, so a cut-off run compares like with like."""
    act = _actual_energy_J(rec)
    if act is None:
        return None, None
    t_end, actual = act
    return _planned_energy_J(rec, t_end), actual


def actual_volume_m3(rec: Recording) -> float | None:
    end = _actual_at_end(rec, "volume_m3")
    if end:
        return end[1]
    ff = _actual_at_end(rec, "fill_factor")
    vn = nominal_volume_m3(rec)
    return ff[1] * vn if ff and vn else None


def cycle_s(rec: Recording) -> float | None:
    # The runner's cycle first: a profile may be sampled finer than it is played.
    v = _float(rec.metadata.get("cycle_s")) or _float(rec.plan_meta.get("cycle_s"))
    if v:
        return v
    # Else the feedback's median step, over the finite steps only (a lost sample's NaN time
    # would make the whole median NaN), as the spilled column's median does.
    t = rec.feedback.get("t_s")
    if t is not None and len(t) > 2:
        steps = Diff(t) if is_spilled(t) else np.diff(t)
        if cols.finite_count(steps):
            step = cols.median(steps)
            return step if step > 0 else None  # a clock that stands still has no cycle
    return None


# -- one run ----------------------------------------------------------------------------------
def compare_run(rec: Recording, limits: Comparison, max_lag_s: float = 2.0) -> RunComparison:
    """All metrics of one recording against its own plan, checked against `limits`."""
    metrics: list[Metric] = []
    notes: list[str] = []
    plan, fb = rec.plan, rec.feedback
    cyc = cycle_s(rec)
    for name in SIGNALS:
        speed = name in SPEEDS
        unit = "rpm" if speed else "N"
        sig = name.rsplit("_", 1)[0]  # hoist_speed, crowd_force, ...
        if name not in plan or name not in fb:
            missing = "plan" if name not in plan else "feedback"
            metrics.append(_check(f"{sig}.rmse_pct", None, "%", limits.speed_rmse_pct_max if speed else limits.force_rmse_pct_max,
                                  f"no {name} in the {missing}"))
            if speed:
                metrics.append(_check(f"{sig}.lag_s", None, "s", limits.speed_lag_s_max, f"no {name} in the {missing}"))
            continue
        st = signal_stats(plan["t_s"], plan[name], fb["t_s"], fb[name], max_lag_s)
        metrics.append(_check(f"{sig}.rmse", st.rmse, unit, None, f"{st.samples} samples"))
        metrics.append(_check(f"{sig}.rmse_pct", st.rmse_pct, "%", limits.speed_rmse_pct_max if speed else limits.force_rmse_pct_max,
                              "RMSE in % of the planned peak"))
        metrics.append(_check(f"{sig}.max_error", st.max_error, unit, None))
        if math.isfinite(st.lag_s):
            lag_note = f"{st.lag_s / cyc:.2f} cycles of {cyc * 1e3:g} ms" if cyc else ""
        else:
            # lag_s searches at most a quarter of the run each way
            window_s = min(max_lag_s, st.samples * cyc / 4) if cyc else max_lag_s
            lag_note = (f"no correlation peak within ±{window_s:.3g} s "
                        "(the signal barely moves or is a straight line, or the delay is beyond the window)") if st.samples else ""
        metrics.append(_check(f"{sig}.lag_s", st.lag_s, "s", limits.speed_lag_s_max if speed else None, lag_note, absolute=True))
        metrics.append(_check(f"{sig}.r2", st.r2, "", None))

    ff_p, ff_a = fill_factors(rec)
    metrics.append(_check("fill_factor.planned", ff_p, "", None))
    metrics.append(_check("fill_factor.actual", ff_a, "", None))
    err = abs(ff_a - ff_p) if ff_a is not None and ff_p is not None else None
    metrics.append(_check("fill_factor.error", err, "", limits.fill_factor_error_max, "" if err is not None else
                          "fill factor (or volume and V_n) missing from plan or feedback"))

    e_p, e_a = energies_J(rec)
    metrics.append(_check("energy.planned_J", e_p, "J", None, "load side, Eq. 15-16"))
    derived = (e_a is not None and _actual_at_end(rec, "hoist_energy_J") is None
               and "extra.rope_speed_m_s" not in fb)
    metrics.append(_check("energy.actual_J", e_a, "J", None,
                          "load side from the measured motor speeds and forces (the link reports no energies)"
                          if derived else "load side ∫F·v dt, Eq. 15-16"))
    e_err = 100.0 * abs(e_a - e_p) / abs(e_p) if e_a is not None and e_p else None  # a regenerating plan has E < 0
    metrics.append(_check("energy.error_pct", e_err, "%", limits.energy_error_pct_max, "load side against load side" if e_err is not None else
                          "hoist/crowd energy missing from plan or feedback"))
    vol = actual_volume_m3(rec)
    if e_a is not None and vol:
        metrics.append(_check("energy.per_volume_kWh_m3", e_a / J_PER_KWH / vol, "kWh/m3", None, "J3, Eq. 14, actual"))
    others = other_energies_J(rec)
    for metric, _c, _p, note in OTHER_ENERGIES:
        if metric in others:
            metrics.append(_check(metric, others[metric], "J", None, note))
    if "energy.electrical_J" in others and vol:
        metrics.append(_check("energy.electrical_per_volume_kWh_m3", others["energy.electrical_J"] / J_PER_KWH / vol,
                              "kWh/m3", None, "E_per of Table 5 if it is electrical"))

    tm = rec.timing
    late = tm.get("lateness_s")
    if late is not None and cols.finite_count(late):
        metrics.append(_check("timing.lateness_p50_s", cols.percentile(late, 50), "s", None))
        metrics.append(_check("timing.lateness_p99_s", cols.percentile(late, 99), "s", limits.timing_p99_lateness_s_max))
        metrics.append(_check("timing.lateness_max_s", cols.nan_extrema(late)[1], "s", None))
    else:
        metrics.append(_check("timing.lateness_p99_s", None, "s", limits.timing_p99_lateness_s_max, "no /timing messages"))
    for rtt in ("write_rtt_s", "read_rtt_s"):
        x = tm.get(rtt)
        if x is not None and cols.finite_count(x):
            metrics.append(_check(f"timing.{rtt[:-2]}_p99_s", cols.percentile(x, 99), "s", None))
    over = tm.get("overrun")
    n_over = sum(int(np.count_nonzero(b)) for (b,) in pieces(over)) if over is not None and len(over) else 0
    pct = 100.0 * n_over / len(over) if over is not None and len(over) else None
    metrics.append(_check("timing.overruns_pct", pct, "%", limits.overruns_pct_max,
                          f"{n_over} of {len(over)} cycles" if pct is not None
                          else "no /timing messages"))

    levels = [e.get("level") for e in rec.events]
    n_err = sum(1 for lv in levels if lv == "error")
    kinds = sorted({str(e.get("kind")) for e in rec.events if e.get("level") == "error"})
    metrics.append(_check("events.errors", float(n_err), "events", limits.error_events_max, ", ".join(kinds)))
    # A run cut off by a crash did not do what it was asked, whatever its partial metrics say.
    # A damaged file (a chunk failed its CRC) lost data in the middle: its metrics are not the run's.
    intact = not rec.truncated and not rec.damage
    why = "; ".join(x for x in (rec.cut_reason if rec.truncated else "", rec.damage_line()) if x)
    metrics.append(Metric("recording.complete", 1.0 if intact else 0.0, "", 1.0, intact,
                          why or "1 = the recording ends with its summary and footer, every CRC holds",
                          bound="equal"))
    if not intact:
        notes.append(rec.status_line())
    if not fb:
        notes.append("no /feedback messages: nothing to compare")
    passed = all(m.passed is not False for m in metrics)
    return RunComparison(metrics, passed, rec.label, rec.truncated, notes)


# -- several runs (Fig. 16, Table 5) ----------------------------------------------------------
@dataclass(frozen=True)
class RunSummary:
    label: str
    J: float | None  # the plan's objective, as the planner recorded it
    J_actual: float | None  # Eq. 17 on the actual t_f, V and energy (weights and bounds of the rig)
    V_m3: float | None
    fill_factor: float | None
    t_f_s: float | None
    energy_per_volume_kWh_m3: float | None
    rmse_vs_reference: dict[str, float]  # actual vs the reference run's actual, per signal
    truncated: bool
    plant_set: str = ""  # the plant that ran ("machine", "ideal"; "" if not recorded)


def _attached_rig(rec: Recording) -> dict:
    for name, data in rec.attachments.items():
        if name.endswith(".toml") and name.startswith("rig"):
            try:
                return tomllib.loads(data.decode())
            except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError):
                return {}
    return {}


def objective_J(t_f_s: float, V_m3: float, energy_J: float, rig: dict) -> float | None:
    """Eq. 17 with the normalisation of Eq. 27: J = Σ w_i (J_i − J_i,min)/(J_i,max − J_i,min),
    J1 = t_f (Eq. 12), J2 = |1 − V/V_n| (Eq. 13), J3 = (E_h + E_c)/V in kWh/m³ (Eq. 14).
    Weights, bounds and V_n from a rig table ([objective], [limits]); None if it lacks them."""
    try:
        obj, vn = rig["objective"], float(rig["limits"]["V_n_m3"])
        w = [float(x) for x in obj["weights"]]
        bounds = [obj["J1_s"], obj["J2"], obj["J3_kWh_m3"]]
    except (KeyError, TypeError, ValueError):
        return None
    if not V_m3 or V_m3 <= 0:
        return None
    js = (t_f_s, abs(1.0 - V_m3 / vn), energy_J / J_PER_KWH / V_m3)
    return float(sum(wi * normalise(j, b) for wi, j, b in zip(w, js, bounds)))


def summarise_runs(recs: list[Recording]) -> list[RunSummary]:
    """The Table 5 columns per run (J as planned and as achieved, actual V, fill factor, t_f,
    energy per volume) and each run's RMSE against the first run's actual."""
    out = []
    ref = recs[0].feedback if recs else {}
    for rec in recs:
        vol = actual_volume_m3(rec)
        _, ff = fill_factors(rec)
        _, e_a = energies_J(rec)
        t_f = _meta_float(rec, "t_f_s")
        if t_f is None and rec.plan.get("t_s") is not None and len(rec.plan["t_s"]):
            span = cols.nan_extrema(rec.plan["t_s"])
            t_f = span[1] if span else math.nan
        j_act = objective_J(t_f, vol, e_a, _attached_rig(rec)) if None not in (t_f, vol, e_a) else None
        rm = {}
        fb = rec.feedback
        for name in SIGNALS:
            if name in fb and name in ref and "t_s" in fb and "t_s" in ref:
                t, p, a = align(ref["t_s"], ref[name], fb["t_s"], fb[name])
                rm[name] = rmse(p, a)
                for col in (t, p, a):
                    if isinstance(col, cols.SpillColumn):
                        col.discard()
        out.append(RunSummary(rec.label, _meta_float(rec, "J"), j_act, vol, ff, t_f,
                              e_a / J_PER_KWH / vol if e_a is not None and vol else None, rm, not rec.intact,
                              rec.metadata.get("plant_set", "")))
    return out
