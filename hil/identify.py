"""Plant identification: fit the FMU's parameters to recorded runs (`hil identify`).

A recording holds what the bench sent each cycle (/setpoint) and what came back (/feedback).
`load_replay()` turns it into the plant's input sequence — the recorded setpoints through the
register codec and the PLC's scan logic, as the `fmu:` link hands them to the inverters, with
the scans of the runner's safe start in front, one plant step per PLC scan (the PLC's cycle
counter; one per cycle for the lock-step `fmu:` link) — and the measured signals per cycle.
`identify()` then replays those inputs through the batch `fmu.plant.ShovelPlant.run()` and fits
the chosen rig keys by bounded nonlinear least squares (scipy.optimize.least_squares, trust
region reflective) on the residuals of speeds and forces, each signal scaled by its recorded
standard deviation so that rpm and N count alike.

Parameters are fitted as u = ln(value / start): positive values stay positive, a step means the
same relative change for every parameter, and the bounds (start / 4 .. start * 4, clipped to
what the FMU accepts) are boxes in u. Confidence intervals come from the Jacobian J at the
solution: cov(u) = s^2 (J^T J)^-1 with s^2 = SSR / (m - p), the variance inflated by
(1 + rho) / (1 - rho) for the lag-1 autocorrelation rho of the residuals (they are not white:
neighbouring cycles share their errors), and 95 % intervals value * exp(+-1.96 sigma_u).
Parameters the data cannot tell apart show as wide intervals and correlations near +-1.
"""

from __future__ import annotations

import json
import logging
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.rig import Rig, RigError, dump_toml, load_rig, parse_rig
from planner.errors import UserError

log = logging.getLogger(__name__)

# Rig keys that feed the FMU's physics and that recorded speeds and forces can inform. Keys the
# rig does not have (an older or newer plant) are left out at run time, see identifiable_keys().
CANDIDATE_KEYS: tuple[str, ...] = tuple(
    [f"drives.{d}.{k}" for d in ("hoist", "crowd") for k in (
        "inertia_kgm2", "speed_loop_bandwidth_rad_s", "efficiency", "backdriven_efficiency",
        "coulomb_friction_Nm", "viscous_friction_Nms", "current_lag_s", "analog_filter_s", "ramp_rpm_s",
    )]
    + ["material.K1_Pa", "material.psi", "material.density_kg_m3", "structure.m_0_kg", "structure.m_h_kg",
       "plant.fill_efficiency", "plant.resistance_depth_exponent", "plant.resistance_inertia_factor"]
)  # not signal.analog_output_delay_s: the plant rounds it to whole internal steps, a staircase
# What a dig's speeds and forces determine one by one (docs/identify.md): the stiffness of each
# speed loop, the resistance law and the loaded mass.
DEFAULT_KEYS: tuple[str, ...] = (
    "drives.hoist.speed_loop_bandwidth_rad_s", "drives.crowd.speed_loop_bandwidth_rad_s",
    "material.K1_Pa", "material.psi",
)
# Signals fitted by default: what every link reads. Others (e.g. hoist_torque_Nm) when recorded.
DEFAULT_SIGNALS: tuple[str, ...] = ("hoist_speed_rpm", "crowd_speed_rpm", "hoist_force_N", "crowd_force_N")
MAIN_SIGNALS = set(DEFAULT_SIGNALS)  # top-level /feedback fields; the rest are under extra.
BOUND_FACTOR = 4.0  # bounds: start / 4 .. start * 4
CI_REL_MAX = 0.10  # a 95 % interval wider than +-10 % is reported as poorly determined
CORR_MAX = 0.95  # |correlation| above this: the data determine a combination, not each
MAX_DELAY_CYCLES = 3  # transport delays tried between the replayed plant and the recorded feedback
RHO_MODEL_ERROR = 0.8  # residuals this serially correlated are model error, not measurement noise
Z95 = 1.959963984540054


class IdentifyError(UserError, ValueError):
    """Identification cannot run: not a recording, nothing to replay, an unknown parameter."""


# -- the recorded runs ---------------------------------------------------------------------------

@dataclass
class Replay:
    """One recorded run as the plant saw it: what the PLC handed the inverters each recorded
    cycle, how many PLC scans (plant steps) each cycle spanned, and the measured signals.

    A lock-step `fmu:` run steps the plant once per cycle. A PLC on its own clock does not: its
    cycle counter (recorded in /feedback) says how many scans ran between two reads of the
    bench — none when the bench read twice within one scan, two when the bench fell behind."""

    path: Path
    rig: Rig | None  # the rig the run was recorded with (its rig.toml attachment)
    surface: object | None  # planner.surface.Surface of the plan, None: no pile
    start_yz_m: tuple[float, float] | None
    cycle_s: float
    hoist_mA: np.ndarray  # the PLC's analog outputs per recorded cycle
    crowd_mA: np.ndarray
    enable: np.ndarray  # drives enabled per recorded cycle
    skip: int  # scans of the safe start before the first recorded cycle (zero setpoints)
    scans: np.ndarray  # plant steps per recorded cycle (1 each for a lock-step run)
    measured: dict[str, np.ndarray]  # signal -> value per recorded cycle
    truncated: bool = False
    zero_mA: float = 0.0
    pre_enable: np.ndarray | None = None  # drives enabled in each of the `skip` scans (None: all)

    @property
    def cycles(self) -> int:
        return len(self.hoist_mA)

    @property
    def lockstep(self) -> bool:
        return bool(np.all(self.scans == 1))

    def plant_inputs(self, delay: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(hoist_mA, crowd_mA, enable) per plant step, and the step whose outputs each recorded
        cycle read. `delay`: the scans of cycle k ran on the setpoints of cycle k - delay (a
        link's transport delay in cycles; the cycles before the first get zero, enabled)."""
        k = np.arange(self.cycles) - delay
        src = np.clip(k, 0, None)
        h = np.where(k >= 0, self.hoist_mA[src], self.zero_mA)
        c = np.where(k >= 0, self.crowd_mA[src], self.zero_mA)
        en = np.where(k >= 0, self.enable[src], True)
        z = np.full(self.skip, self.zero_mA)
        hs = np.concatenate([z, np.repeat(h, self.scans)])
        cs = np.concatenate([z, np.repeat(c, self.scans)])
        pre = np.ones(self.skip, bool) if self.pre_enable is None else np.asarray(self.pre_enable, bool)
        es = np.concatenate([pre, np.repeat(en, self.scans)])
        index = self.skip + np.cumsum(self.scans) - 1
        return hs, cs, es, np.maximum(index, 0)


def _scans_per_cycle(counter: np.ndarray | None, n: int) -> np.ndarray:
    """Plant steps per recorded cycle from the PLC's 16-bit cycle counter; one each when the
    counter is missing or does not look like a running scan counter."""
    ones = np.ones(n, dtype=np.int64)
    if counter is None or len(counter) < n or not np.all(np.isfinite(counter[:n])):
        return ones
    d = np.mod(np.diff(counter[:n].astype(np.int64)), 65536)
    if n < 2 or not 0.5 <= d.mean() <= 2.0 or d.max() > 100:
        return ones
    return np.concatenate([[1], d])


class _InputTap:
    """Stands in for the plant behind the PLC logic: keeps what the PLC hands to the inverters."""

    def __init__(self) -> None:
        self.inputs: list[tuple[float, float, bool]] = []

    def set_inputs(self, hoist_setpoint_mA: float, crowd_setpoint_mA: float, enable: bool = True) -> None:
        self.inputs.append((hoist_setpoint_mA, crowd_setpoint_mA, bool(enable)))

    def step(self) -> dict:
        return {}


def _plan_context(path: Path, attachments: dict[str, bytes]):
    """Surface and start pose from the recording's plan.json (one plan or `--method all`)."""
    from planner.surface import Surface

    raw = attachments.get("plan.json")
    if raw is None:
        log.warning("%s: no plan.json attached; the replay digs no pile", path)
        return None, None
    try:
        doc = json.loads(raw)
        if "plans" in doc:
            doc = next((e for e in doc["plans"] if e.get("method") == doc.get("exported")), doc["plans"][0])
        return Surface.from_dict(doc["surface"]), (float(doc["start"]["y_m"]), float(doc["start"]["z_m"]))
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise IdentifyError(f"{path}: plan.json attachment has no usable surface/start ({exc})") from None


def _enable_cycles(events: list[dict]) -> int:
    """Scans of the runner's safe start before cycle 0 (its 'enabled' event says how many)."""
    for e in events:
        if e.get("kind") == "enabled":
            m = re.search(r"after (\d+) cycle", str(e.get("message", "")))
            if m:
                return int(m.group(1))
    return 1


def load_replay(path: str | Path, signals: Sequence[str] = DEFAULT_SIGNALS) -> Replay:
    """Read a recording into a Replay. Raises IdentifyError (naming the file) for a file that is
    not a recording, holds no setpoints or feedback, or lacks a requested signal."""
    from logs.reader import RecordingError, read_recording
    from plc_interface.link import CTRL_ENABLE, CTRL_STOP, Setpoints
    from plc_interface.plc_logic import PlcLogic
    from plc_interface.regmap import RegisterCodec

    path = Path(path)
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        raise IdentifyError(str(exc)) from None
    sp, fb = rec.setpoint, rec.feedback
    if not sp or "hoist_setpoint_mA" not in sp:
        raise IdentifyError(f"{path}: no setpoints recorded (/setpoint is empty); nothing to replay")
    if not fb:
        raise IdentifyError(f"{path}: no feedback recorded (/feedback is empty); nothing to fit")
    n = min(len(sp["hoist_setpoint_mA"]), len(fb["log_time_ns"]))
    if n < 10:
        raise IdentifyError(f"{path}: only {n} recorded cycles; too short to identify anything")
    measured = {}
    for s in signals:
        col = s if s in MAIN_SIGNALS else f"extra.{s}"
        if col not in fb:
            have = sorted(c.removeprefix("extra.") for c in fb if c not in ("log_time_ns", "cycle", "t_s"))
            raise IdentifyError(f"{path}: signal {s!r} not recorded; recorded: {', '.join(have)}")
        measured[s] = np.asarray(fb[col][:n], dtype=float)
        if not np.all(np.isfinite(measured[s])):
            raise IdentifyError(f"{path}: signal {s!r} has missing values")

    rig = None
    if "rig.toml" in rec.attachments:
        try:
            rig = parse_rig(rec.attachments["rig.toml"].decode("utf-8"), f"{path}:rig.toml")
        except (RigError, UnicodeDecodeError) as exc:
            log.warning("%s: attached rig not usable (%s); using the given rig for the replay", path, exc)
    replay_rig = rig or load_rig()
    surface, start = _plan_context(path, rec.attachments)
    cycle_s = float(rec.metadata.get("cycle_s") or replay_rig.plc.cycle_s)

    # The PLC's view of the run: the same codec (quantisation) and scan logic as the fmu: link.
    codec = RegisterCodec.from_rig(replay_rig)
    tap = _InputTap()
    logic = PlcLogic(replay_rig, tap)
    z = replay_rig.signal.zero_mA
    skip = _enable_cycles(rec.events)
    scans = 0

    def scan(setpoints, heartbeat):
        nonlocal scans
        command, hb = codec.decode_setpoints(codec.encode_setpoints(setpoints, heartbeat))
        logic.scan(command, hb, scans * cycle_s)
        scans += 1

    # The runner's safe start: one status read (a scan with the link's initial stop command,
    # drives disabled), then the enable scans at zero setpoints until the PLC reports ready.
    scan(Setpoints(z, z, CTRL_STOP), 0)
    for k in range(skip):
        scan(Setpoints(z, z, CTRL_ENABLE), k + 1)
    pre_enable = np.asarray([e for _h, _c, e in tap.inputs], dtype=bool)
    del tap.inputs[:]
    hb = sp.get("heartbeat", np.arange(n) + skip + 1)
    cw = sp["control_word"]
    for k in range(n):
        scan(Setpoints(float(sp["hoist_setpoint_mA"][k]), float(sp["crowd_setpoint_mA"][k]), int(cw[k])), int(hb[k]))
    arr = np.asarray([(h, c, float(e)) for h, c, e in tap.inputs])
    scans = _scans_per_cycle(fb.get("cycle_counter"), n)
    return Replay(path, rig, surface, start, cycle_s, arr[:, 0], arr[:, 1], arr[:, 2] > 0.5, len(pre_enable), scans,
                  measured, rec.truncated, z, pre_enable)


# -- the parameters ------------------------------------------------------------------------------

def _get(data: dict, key: str):
    for part in key.split("."):
        data = data[part]
    return data


def _set(data: dict, key: str, value) -> None:
    *head, last = key.split(".")
    for part in head:
        data = data.setdefault(part, {})
    data[last] = value


def fmu_parameter_of(rig: Rig, key: str) -> str | None:
    """The FMU parameter a rig key feeds, found by changing the key and seeing which FMU
    parameter follows (so the plant's own table stays the one source of the mapping)."""
    from fmu.variables import parameter_values

    data = rig.toml_dict()
    try:
        value = _get(data, key)
    except (KeyError, TypeError):
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value == 0:
        return None
    base = parameter_values(rig)
    _set(data, key, float(value) * 0.97)
    try:
        changed = parameter_values(Rig.model_validate(data))
    except ValueError:
        return None
    names = [n for n, v in base.items() if isinstance(v, float) and changed[n] != v]
    return names[0] if len(names) == 1 else None


def identifiable_keys(rig: Rig) -> dict[str, str]:
    """rig key -> FMU parameter for every candidate key this rig and plant have."""
    out = {}
    for key in CANDIDATE_KEYS:
        name = fmu_parameter_of(rig, key)
        if name is not None:
            out[key] = name
    return out


@dataclass(frozen=True)
class Parameter:
    key: str  # rig key, e.g. "drives.hoist.speed_loop_bandwidth_rad_s"
    fmu_name: str
    start: float
    lo: float
    hi: float


def resolve_parameters(rig: Rig, names: Sequence[str] | None) -> list[Parameter]:
    """The parameters to fit: rig keys or FMU parameter names (None: DEFAULT_KEYS). Raises
    IdentifyError naming an unknown one and listing the valid ones."""
    from fmu.variables import by_name, variable_table

    known = identifiable_keys(rig)
    by_fmu = {v: k for k, v in known.items()}
    wanted = list(names) if names else [k for k in DEFAULT_KEYS if k in known]
    keys = []
    for n in wanted:
        key = n if n in known else by_fmu.get(n)
        if key is None:
            raise IdentifyError(f"unknown parameter {n!r}; identifiable: {', '.join(known)}")
        if key not in keys:
            keys.append(key)
    table = by_name(variable_table(rig))
    params = []
    for key in keys:
        name = known[key]
        start = float(_get(rig.toml_dict(), key))
        v = table[name]
        lo = max(start / BOUND_FACTOR, v.lo * (1 + 1e-9) if v.lo_open else v.lo)
        hi = min(start * BOUND_FACTOR, v.hi * (1 - 1e-9) if v.hi_open else v.hi)
        if not lo < start <= hi:
            raise IdentifyError(f"{key} = {start} in {rig.source}: needs a positive start inside the FMU's range")
        params.append(Parameter(key, name, start, lo, hi))
    return params


# -- the model -----------------------------------------------------------------------------------

# Effects of the measurement alone, not of the plant's motion: off in the model, so the fit
# compares the recorded (noisy, quantised) signals with the exact ones. A quantised output is a
# staircase in the parameters, which a finite-difference Jacobian cannot follow.
MEASUREMENT_ONLY = ("sensor_noise_rpm", "sensor_noise_N", "hoist_encoder_ppr", "crowd_encoder_ppr")


def _quiet(rig: Rig) -> dict[str, float]:
    """FMU parameters that switch off the measurement's own effects (MEASUREMENT_ONLY)."""
    from fmu.variables import parameter_values

    have = parameter_values(rig)
    return {n: type(have[n])(0) for n in MEASUREMENT_ONLY if n in have}


def simulate(replay: Replay, rig: Rig, values: dict[str, float] | None = None, *, fmu_path=None,
             signals: Sequence[str] = DEFAULT_SIGNALS, noise: bool = False, delay: int = 0) -> dict[str, np.ndarray]:
    """Replay the recorded inputs through the plant with `rig` and FMU parameter overrides
    `values`; the signals per recorded cycle. The measurement's noise and quantisation are off
    unless `noise` (which reproduces a recording of the same plant bit for bit).
    `delay`: transport delay in cycles (Replay.plant_inputs)."""
    from fmu.plant import ShovelPlant, ensure_fmu

    params = {**({} if noise else _quiet(rig)), **(values or {})}
    h, c, en, index = replay.plant_inputs(delay)
    with ShovelPlant(fmu_path or ensure_fmu(), rig, surface=replay.surface, start_yz_m=replay.start_yz_m,
                     step_s=replay.cycle_s, parameters=params) as plant:
        out = plant.run(h, c, en, names=tuple(signals))
    return {s: out[s][index] for s in signals}


# -- the fit -------------------------------------------------------------------------------------

@dataclass
class Estimate:
    key: str
    fmu_name: str
    start: float
    value: float
    ci_low: float  # 95 % confidence interval
    ci_high: float
    rel_sigma: float  # standard deviation of ln(value): about the relative standard error
    at_bound: bool
    warnings: list[str] = field(default_factory=list)

    @property
    def ci_rel(self) -> float:
        """Half width of the 95 % interval relative to the value (larger side)."""
        return max(self.ci_high / self.value - 1.0, 1.0 - self.ci_low / self.value)


@dataclass
class TrackingError:
    """Model against recording for one signal: RMSE in its unit and as % of the recorded peak."""

    signal: str
    rmse: float
    nrmse_pct: float


@dataclass
class FitResult:
    estimates: list[Estimate]
    before: list[TrackingError]
    after: list[TrackingError]
    correlation: np.ndarray
    evaluations: int
    time_s: float
    cost_start: float
    cost: float
    autocorrelation: float  # lag-1 autocorrelation of the residuals (the CI inflation)
    message: str
    rig: Rig  # the rig the fit started from
    recordings: list[Path]
    signals: tuple[str, ...]
    delays: list[int]  # per recording: cycles the setpoints reached the plant late
    converged: bool = True

    @property
    def warnings(self) -> list[str]:
        out = [f"{e.key}: {w}" for e in self.estimates for w in e.warnings]
        if not self.converged:
            out.append("the fit stopped at its budget of plant runs before converging (--max-evaluations)")
        if self.autocorrelation > RHO_MODEL_ERROR:
            out.append(f"the residuals left are not noise (lag-1 autocorrelation {self.autocorrelation:.2f}): the "
                       "plant differs from the recording in something not fitted, so the estimates may be biased "
                       "beyond their intervals")
        return out

    @property
    def values(self) -> dict[str, float]:
        """rig key -> identified value."""
        return {e.key: e.value for e in self.estimates}

    def fragment(self) -> str:
        """A rig fragment (TOML, the rig's own section and key names) loadable with `--rig`:
        the identified keys, plus every key where the starting rig differs from the default so
        that the fragment alone reproduces what was fitted."""
        from hil.rig import load_rig as _load

        data: dict = {}
        default, base = _flat(_load().toml_dict()), _flat(self.rig.toml_dict())
        carried = []
        for key, value in base.items():
            if default.get(key) != value:
                _set(data, key, value)
                carried.append(key)
        for e in self.estimates:
            _set(data, e.key, float(f"{e.value:.6g}"))
        lines = [f"# Plant parameters identified by `hil identify` from {', '.join(str(p) for p in self.recordings)}",
                 f"# starting rig: {self.rig.source}; signals fitted: {', '.join(self.signals)}",
                 f"# setpoints replayed {', '.join(map(str, self.delays))} cycle(s) late; "
                 f"{self.evaluations} plant runs in {self.time_s:.1f} s; {self.message}"]
        for e in self.estimates:
            lines.append(f"# {e.key} = {e.value:.6g} (95 % CI {e.ci_low:.4g} .. {e.ci_high:.4g}; start {e.start:.6g})"
                         + ("" if not e.warnings else "  WARNING: " + "; ".join(e.warnings)))
        for b, a in zip(self.before, self.after):
            lines.append(f"# {b.signal}: RMSE {b.rmse:.4g} -> {a.rmse:.4g} ({b.nrmse_pct:.2f} % -> {a.nrmse_pct:.2f} % of peak)")
        if carried:
            lines.append(f"# carried over from the starting rig (differ from the default): {', '.join(carried)}")
        return "\n".join(lines) + "\n\n" + dump_toml(data)


def _flat(data: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def tracking_errors(replays: Sequence[Replay], simulated: Sequence[dict[str, np.ndarray]],
                    signals: Sequence[str]) -> list[TrackingError]:
    """RMSE of the model against the recordings per signal, and in % of the recorded peak."""
    out = []
    for s in signals:
        meas = np.concatenate([r.measured[s] for r in replays])
        sim = np.concatenate([y[s] for y in simulated])
        rmse = float(np.sqrt(np.mean((sim - meas) ** 2)))
        peak = float(np.max(np.abs(meas)))
        out.append(TrackingError(s, rmse, 100.0 * rmse / peak if peak > 0 else math.nan))
    return out


class _Progress:
    """One self-rewriting line on a terminal; silent otherwise."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()

    def update(self, evaluations: int, cost: float, best: float) -> None:
        if self.enabled:
            self.stream.write(f"\ridentify: {evaluations:4d} plant runs, cost {cost:10.4g}, best {best:10.4g}, "
                              f"{time.perf_counter() - self.t0:6.1f} s")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def identify(recordings: Sequence[str | Path | Replay], rig: Rig | None = None, params: Sequence[str] | None = None,
             *, fmu_path=None, signals: Sequence[str] = DEFAULT_SIGNALS, max_evaluations: int = 400,
             delay_cycles: int | None = None, progress: bool = True,
             on_evaluation: Callable[[int, float], None] | None = None) -> FitResult:
    """Fit `params` (rig keys or FMU names; None: DEFAULT_KEYS) of the plant to `recordings`.

    `rig` is the starting point and supplies every other parameter (None: the rig attached to
    the first recording, else the embedded default). `delay_cycles`: how many cycles the recorded
    feedback lags the replayed plant (None: chosen per recording, 0..MAX_DELAY_CYCLES, by the
    smallest residual at the start). Returns the estimates with 95 % confidence intervals, the
    correlation of the estimates and the tracking error before and after."""
    from scipy.optimize import least_squares

    from fmu.plant import PlantError, ensure_fmu

    t0 = time.perf_counter()
    signals = tuple(signals)
    if not recordings:
        raise IdentifyError("no recording given")
    replays = [r if isinstance(r, Replay) else load_replay(r, signals) for r in recordings]
    for r in replays:
        missing = [s for s in signals if s not in r.measured]
        if missing:
            raise IdentifyError(f"{r.path}: signal(s) {', '.join(missing)} not loaded")
    if rig is None:
        rig = replays[0].rig or load_rig()
    plist = resolve_parameters(rig, params)
    fmu_path = fmu_path or ensure_fmu()
    x0 = np.zeros(len(plist))
    lo = np.array([math.log(p.lo / p.start) for p in plist])
    hi = np.array([math.log(p.hi / p.start) for p in plist])
    # Each signal counts alike: residuals in units of its recorded spread, each signal's sum of
    # squares averaged over its samples.
    scale = {}
    for s in signals:
        meas = np.concatenate([r.measured[s] for r in replays])
        scale[s] = max(float(np.std(meas)), 1e-6 * max(1.0, float(np.max(np.abs(meas)))), 1e-9)
        scale[s] *= math.sqrt(len(meas))

    def values_of(x):
        return {p.fmu_name: p.start * math.exp(float(xi)) for p, xi in zip(plist, x)}

    def run_all(x, delays):
        return [simulate(r, rig, values_of(x), fmu_path=fmu_path, signals=signals, delay=d)
                for r, d in zip(replays, delays)]

    def replay_cost(r, y):
        return sum(float(np.sum(((y[s] - r.measured[s]) / scale[s]) ** 2)) for s in signals)

    evaluations = 0
    best = math.inf
    bar = _Progress() if progress else None
    def choose_delays(x):
        """The link's transport delay in whole cycles, per recording: a lock-step fmu: recording
        answers in the same cycle (0), a PLC on its own clock later."""
        nonlocal evaluations
        if delay_cycles is not None:
            return [int(delay_cycles)] * len(replays)
        out = []
        for r in replays:
            if r.lockstep:
                out.append(0)
                continue
            costs = [replay_cost(r, simulate(r, rig, values_of(x), fmu_path=fmu_path, signals=signals, delay=d))
                     for d in range(MAX_DELAY_CYCLES + 1)]
            evaluations += len(costs)
            out.append(int(np.argmin(costs)))
        return out

    delays = choose_delays(x0)
    sims0 = run_all(x0, delays)
    evaluations += 1
    m = sum(r.cycles for r in replays) * len(signals)

    def residuals(x):
        nonlocal evaluations, best
        evaluations += 1
        try:
            sims = run_all(x, delays)
        except PlantError as exc:  # a corner of the box the FMU refuses: a large, finite residual
            log.debug("plant refused %s: %s", values_of(x), exc)
            return np.full(m, 10.0 / math.sqrt(m / len(signals)))
        res = np.concatenate([(y[s] - r.measured[s]) / scale[s] for r, y in zip(replays, sims) for s in signals])
        cost = float(res @ res)
        best = min(best, cost)
        if bar is not None:
            bar.update(evaluations, cost, best)
        if on_evaluation is not None:
            on_evaluation(evaluations, cost)
        return res

    before = tracking_errors(replays, sims0, signals)
    cost_start = sum(replay_cost(r, y) for r, y in zip(replays, sims0))
    x = x0
    try:
        # The delay that fits best at the start values may not at the solution (a wrong loop
        # bandwidth looks like a timing error): refit until the delay no longer changes.
        for _ in range(3):
            # scipy counts the steps, not the Jacobian's p runs per step: budget in plant runs
            sol = least_squares(residuals, x, bounds=(lo, hi), method="trf", x_scale=1.0, diff_step=1e-3,
                                xtol=1e-6, ftol=1e-10, gtol=1e-10,
                                max_nfev=max(2, max_evaluations // (len(plist) + 1)))
            x = sol.x
            again = choose_delays(x)
            if again == delays:
                break
            delays = again
    finally:
        if bar is not None:
            bar.close()
    after = tracking_errors(replays, run_all(sol.x, delays), signals)
    evaluations += 1
    estimates, corr, rho = _confidence(plist, sol)
    return FitResult(estimates, before, after, corr, evaluations, time.perf_counter() - t0, cost_start,
                     float(2 * sol.cost), rho, sol.message, rig, [r.path for r in replays], signals, delays,
                     converged=sol.status > 0)


def _confidence(plist: list[Parameter], sol) -> tuple[list[Estimate], np.ndarray, float]:
    """Estimates with 95 % intervals from the Jacobian at the solution (module docstring)."""
    J, res = np.asarray(sol.jac), np.asarray(sol.fun)
    m, p = J.shape
    s2 = float(res @ res) / max(m - p, 1)
    rho = float(np.clip(np.corrcoef(res[:-1], res[1:])[0, 1], 0.0, 0.99)) if m > 2 and np.std(res) > 0 else 0.0
    s2 *= (1.0 + rho) / (1.0 - rho)
    JtJ = J.T @ J
    cov = s2 * np.linalg.pinv(JtJ)
    sens = np.sqrt(np.diag(JtJ))
    sigma = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(sigma > 0, sigma, np.nan)
        corr = cov / np.outer(d, d)
    estimates = []
    for i, par in enumerate(plist):
        x = float(sol.x[i])
        value = par.start * math.exp(x)
        warn = []
        sig = float(sigma[i])
        # A parameter the residuals do not move at all has no finite variance (pinv drops it).
        if sens[i] <= 1e-9 * max(float(np.max(sens)), 1e-300):
            sig = math.inf
            warn.append("the recorded signals do not depend on it: not identifiable from these runs")
        ci_low, ci_high = value * math.exp(-Z95 * sig), value * math.exp(min(Z95 * sig, 700.0))
        est = Estimate(par.key, par.fmu_name, par.start, value, ci_low, ci_high, sig,
                       at_bound=bool(sol.active_mask[i] != 0), warnings=warn)
        if not warn and est.ci_rel > 10.0:
            warn.append("poorly determined: the 95 % CI spans more than a factor of 10")
        elif not warn and est.ci_rel > CI_REL_MAX:
            warn.append(f"poorly determined: 95 % CI +-{100 * est.ci_rel:.0f} %")
        for j in range(p):
            if j != i and np.isfinite(corr[i, j]) and abs(corr[i, j]) > CORR_MAX:
                warn.append(f"correlated with {plist[j].key} ({corr[i, j]:+.3f}): the data determine a "
                            "combination of the two, not each")
        if est.at_bound:
            warn.append("stopped at its bound (start x 1/4 or x 4, or the FMU's range)")
        estimates.append(est)
    return estimates, corr, rho
