"""The fixed-cycle runner: streams a setpoint profile through a link and records every cycle.

One monotonic clock and an absolute schedule: cycle k starts at t0 + k·cycle, so lateness never
accumulates into drift. Real time sleeps to each start (the last ~0.2 ms spun for precision);
as fast as possible (lock-step) is allowed only when the link's plant is simulated and advances
with each write.

Per cycle: write the profile's setpoints (interpolated onto the runner's cycle), send the
heartbeat, read the feedback, record /setpoint, /feedback and /timing. Safe start: fault reset
if needed, enable with zero setpoints until the PLC reports ready, then run. Safe stop (zero
setpoints, stop bit) at the end, on Ctrl-C, on an exception, on a PLC fault, on link loss
(three consecutive failed cycles) and on every supervised deviation (hil/supervision.py: PLC
state, heartbeat echo, cycle counter, setpoints read back, lateness budget). A run refuses to
start while another client drives the PLC, and refuses a link whose timeout is not below the
PLC's watchdog. Fault injection (hil/faults.py) hooks in at the setpoints, the heartbeat and the
feedback of each cycle.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from hil.stops import (  # noqa: F401  (the outcomes and exit codes are hil.runner's names too)
    ERROR,
    EXIT_CODES,
    FAULT,
    FINISHED,
    INTERRUPTED,
    LINK_LOST,
    LOST_AFTER_CYCLES,
    LinkLoss,
    end_level,
    plc_fault,
    safe_stop,
)
from hil.supervision import DEVIATION, LATE, Stop, Supervision, Supervisor  # noqa: F401
from planner.errors import UserError
from planner.profile import SetpointProfile
from plc_interface.link import (
    CTRL_ENABLE,
    CTRL_FAULT_RESET,
    CTRL_RUN,
    STATUS_FAULT,
    STATUS_READY,
    STATUS_WATCHDOG,
    Feedback,
    Link,
    LinkError,
    Setpoints,
    Status,
)

log = logging.getLogger(__name__)

# The outcomes, their exit codes and the safe stop: hil/stops.py.
SPIN_NS = 200_000  # the last 0.2 ms before a cycle start is spun, not slept


class RunnerError(LinkError):
    """The run could not start or had to stop (the message says why)."""


class ControlRefused(RunnerError):
    """Another client is driving the PLC, or the PLC does not accept the bench's commands: this
    run does not start (and writes nothing). `kind` is the event recorded."""

    def __init__(self, message: str, kind: str = "second_writer"):
        super().__init__(message)
        self.kind = kind


@dataclass
class RunResult:
    outcome: str
    message: str
    cycles: int = 0
    overruns: int = 0
    lateness_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    work_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.outcome]

    def timing_summary(self) -> dict[str, float]:
        lat = self.lateness_s if self.lateness_s.size else np.zeros(1)
        work = self.work_s if self.work_s.size else np.zeros(1)
        return {
            "cycles": self.cycles,
            "overruns": self.overruns,
            "lateness_p50_s": float(np.percentile(lat, 50)),
            "lateness_p99_s": float(np.percentile(lat, 99)),
            "lateness_max_s": float(lat.max()),
            "work_p50_s": float(np.percentile(work, 50)),
            "work_p99_s": float(np.percentile(work, 99)),
        }


class _NullRecorder:
    def setpoint(self, *a, **k): ...
    def feedback(self, *a, **k): ...
    def timing(self, *a, **k): ...
    def event(self, *a, **k): ...


class Progress:
    """One self-rewriting status line on a terminal; silent otherwise."""

    def __init__(self, total_s: float, stream=None, every_s: float = 0.5):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self.total_s, self.every_s, self._last = total_s, every_s, -1.0

    def update(self, t_s: float, lateness_max_ms: float, overruns: int, force: bool = False) -> None:
        if not self.enabled or (not force and t_s - self._last < self.every_s):
            return
        self._last = t_s
        frac = min(1.0, t_s / self.total_s) if self.total_s > 0 else 1.0
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r[{bar:<30}] {t_s:6.2f}/{self.total_s:.2f} s  worst lateness "
                          f"{lateness_max_ms:5.2f} ms  overruns {overruns}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


class Runner:
    def __init__(
        self,
        link: Link,
        profile: SetpointProfile,
        *,
        cycle_s: float,
        realtime: bool = True,
        settle_s: float = 1.0,
        duration_s: float = 0.0,
        recorder=None,
        watchdog_s: float = 0.2,
        lost_after_cycles: int | None = None,
        enable_timeout_s: float = 2.0,
        zero_mA: float = 0.0,
        on_run_start=None,
        progress: bool = True,
        supervision: Supervision | None = None,
        plc_cycle_s: float | None = None,
        faults=None,
        clock_ns=time.monotonic_ns,
        wall_ns=time.time_ns,
    ):
        if not realtime and not link.lockstep:
            raise RunnerError(
                f"link {link.scheme}: as fast as possible needs a simulated plant that advances with "
                "each cycle (fmu:); a PLC or drives run on their own clock — run in real time"
            )
        if cycle_s <= 0:
            raise RunnerError(f"cycle time must be positive, got {cycle_s}")
        plant_step = link.plant_step_s
        if link.lockstep and plant_step and abs(plant_step - cycle_s) > 1e-12:
            # A lock-step plant advances one step per cycle: a mismatch would replay the dig too fast or slow.
            raise RunnerError(f"link {link.scheme}: its plant steps {plant_step:g} s a cycle but the runner "
                              f"cycles every {cycle_s:g} s; open the link with cycle_s={cycle_s:g}")
        timeout = getattr(link, "timeout_s", None)
        if timeout is not None and timeout * (int(getattr(link, "retries", 0)) + 1) >= watchdog_s:
            # One unanswered request must not outlast the PLC's watchdog, or a single timeout
            # trips the PLC and the run is reported as a PLC fault instead of a link problem.
            raise RunnerError(f"link {link.scheme}: its timeout {timeout:g} s x {int(getattr(link, 'retries', 0)) + 1} "
                              f"attempt(s) is not below the PLC watchdog {watchdog_s:g} s (plc.watchdog_s); "
                              "lower plc.timeout_s or ?timeout=")
        self.link, self.profile = link, profile
        self.cycle_s, self.realtime = cycle_s, realtime
        self.rec = recorder or _NullRecorder()
        self.watchdog_s, self.lost_after = watchdog_s, lost_after_cycles or LOST_AFTER_CYCLES
        self.enable_timeout_s = enable_timeout_s
        self.clock_ns, self.wall_ns = clock_ns, wall_ns
        total = duration_s if duration_s > 0 else profile.duration_s + settle_s
        self.n = int(round(total / cycle_s)) + 1
        t = np.arange(self.n) * cycle_s
        # Setpoints on the runner's cycle, zero after the profile ends (prepared before the loop).
        pt = profile.time_s
        self.t_s = t
        self.hoist_mA = np.interp(t, pt, profile["hoist_setpoint_mA"], right=np.nan)
        self.crowd_mA = np.interp(t, pt, profile["crowd_setpoint_mA"], right=np.nan)
        # After the profile: the range's zero (0 mA, or 4 mA so that NE43 sees no wire break).
        self.hoist_mA[np.isnan(self.hoist_mA)] = zero_mA
        self.crowd_mA[np.isnan(self.crowd_mA)] = zero_mA
        self.zero_mA = zero_mA
        # The planned motor speeds on the same cycle, for the tracking alarm (zero after the end).
        # A 0/4-20 mA reference commands one direction only: a planned reversal is sent as zero.
        self.hoist_rpm = np.clip(np.interp(t, pt, profile["hoist_speed_rpm"], right=0.0), 0.0, None)
        self.crowd_rpm = np.clip(np.interp(t, pt, profile["crowd_speed_rpm"], right=0.0), 0.0, None)
        self.plc_cycle_s = plc_cycle_s or cycle_s
        if supervision is None:  # the embedded rig's
            from hil.rig import load_rig

            supervision = load_rig().supervision
        self.supervisor = Supervisor(supervision, cycle_s=cycle_s, plc_cycle_s=plc_cycle_s or cycle_s,
                                     watchdog_s=watchdog_s, realtime=realtime, codec=getattr(link, "codec", None))
        self._can_read_back = supervision.readback and callable(getattr(link, "read_holding", None))
        self.faults = faults  # hil.faults.Injector or None
        self.on_run_start = on_run_start  # called with the wall time (ns) of cycle 0
        self._last_log_ns: int | None = None  # log time of the last cycle run
        self.progress = Progress(total) if progress else None

    # -- helpers ---------------------------------------------------------------------------------
    def _wait_until(self, target_ns: int) -> None:
        while True:
            remaining = target_ns - self.clock_ns()
            if remaining <= 0:
                return
            if remaining > SPIN_NS:
                time.sleep((remaining - SPIN_NS) / 1e9)

    def _event(self, kind: str, message: str, level: str = "info", t_s: float = 0.0, echo: bool = True) -> None:
        if echo:
            getattr(log, "error" if level == "error" else "warning" if level == "warning" else "info")(message)
        self.rec.event(self._event_ns(), kind, message, level=level, t_s=t_s)

    def _event_ns(self) -> int:
        """An event's log time on the run's clock: the wall clock before cycle 0 and in real
        time; as fast as possible, the last cycle's log time (the run's clock runs ahead of
        the wall clock there), so events sit among the cycles they belong to."""
        last = self._last_log_ns
        if last is None:
            return self.wall_ns()
        return max(self.wall_ns(), last) if self.realtime else last

    def _cycle_io(self, sp: Setpoints) -> tuple[int, Feedback]:
        return self.link.cycle(sp)

    def _safe_stop(self, t_s: float, why: str, refused: bool = False) -> None:
        safe_stop(self.link, self._event, t_s, why, refused=refused)

    def _check_no_other_writer(self) -> None:
        """Before the first write: a heartbeat register that changes is another bench's."""
        if not self._can_read_back:
            return
        _, hb0 = self.link.read_holding()
        time.sleep(3 * max(self.plc_cycle_s, self.cycle_s))
        now, hb1 = self.link.read_holding()
        if hb1 != hb0:
            raise ControlRefused(
                f"another client is driving this PLC: its heartbeat register went from {hb0} to {hb1} in "
                f"{3 * max(self.plc_cycle_s, self.cycle_s) * 1e3:.0f} ms (control word 0x{int(now.control_word):04x}); "
                "this run writes nothing: stop the other run first")

    def _start(self) -> None:
        """Fault reset if needed, enable with zero setpoints until ready (on the cycle schedule)."""
        self._check_no_other_writer()
        period = int(round(self.cycle_s * 1e9))  # as in run(): one schedule, one rounding
        t0 = self.clock_ns()
        z = self.zero_mA
        fb = self.link.read()
        refused = self.supervisor.start_mode(fb)
        if refused is not None:
            raise ControlRefused(refused.message, refused.kind)
        if fb.status_word & (STATUS_FAULT | STATUS_WATCHDOG):
            self._event("fault_reset", f"status 0x{fb.status_word:04x} (fault code {fb.fault_code}) at start: "
                        "sending fault reset")
            self._cycle_io(Setpoints(z, z, CTRL_FAULT_RESET))
        k = 0
        while True:
            k += 1
            if self.realtime:
                self._wait_until(t0 + k * period)
            _, fb = self._cycle_io(Setpoints(z, z, CTRL_ENABLE))
            if fb.status_word & STATUS_READY and not fb.status_word & (STATUS_FAULT | STATUS_WATCHDOG):
                break
            if k * self.cycle_s > self.enable_timeout_s:
                raise RunnerError(
                    f"the PLC did not report ready within {self.enable_timeout_s:g} s of enable "
                    f"(status word 0x{fb.status_word:04x}: {', '.join(Status.names(fb.status_word)) or 'no bit set'}; "
                    f"fault code {fb.fault_code})"
                )
        self._event("enabled", f"drives enabled after {k} cycle(s); running")

    # -- the loop --------------------------------------------------------------------------------
    def _begin(self) -> tuple[int, int]:
        """Safe start, then (t0, wall0) of cycle 0."""
        self._start()
        # Cycle 0 starts a short lead after the enable, so that what on_run_start records (the
        # plan, on the run clock) is written before the schedule begins rather than into it.
        lead = int(min(0.05, self.watchdog_s / 4) * 1e9) if self.on_run_start is not None else 0
        t0 = self.clock_ns() + lead
        wall0 = self.wall_ns() + lead
        if self.on_run_start is not None:
            self.on_run_start(wall0)
            behind = self.clock_ns() - t0
            if behind > 0:  # it took longer than the lead: start the schedule now
                t0 += behind
                wall0 += behind
        if self.faults is not None:
            self.faults.start(t0)
        return t0, wall0

    def _record(self, log_ns: int, k: int, t_s: float, sp: Setpoints, hb: int, fb: Feedback, late: float,
                w: float, over: bool) -> None:
        rec = self.rec
        rec.setpoint(log_ns, cycle=k, t_s=t_s, hoist_setpoint_mA=sp.hoist_setpoint_mA,
                     crowd_setpoint_mA=sp.crowd_setpoint_mA, control_word=sp.control_word, heartbeat=hb)
        rec.feedback(log_ns, cycle=k, t_s=t_s, hoist_speed_rpm=fb.hoist_speed_rpm,
                     crowd_speed_rpm=fb.crowd_speed_rpm, hoist_force_N=fb.hoist_force_N,
                     crowd_force_N=fb.crowd_force_N, status_word=fb.status_word,
                     fault_code=fb.fault_code, heartbeat_echo=fb.heartbeat_echo,
                     cycle_counter=fb.cycle_counter, extra=fb.extra)
        rec.timing(log_ns, cycle=k, scheduled_s=t_s, lateness_s=late,
                   write_rtt_s=self.link.last_write_rtt_s, read_rtt_s=self.link.last_read_rtt_s,
                   work_s=w, overrun=bool(over))

    def _read_back(self, k: int, t_s: float, wrote: tuple[Setpoints, int] | None) -> Stop | None:
        """Read the PLC's holding registers and compare them with last cycle's write."""
        if wrote is None or not self._can_read_back:
            return None
        held, held_hb = self.link.read_holding()
        return self.supervisor.readback(k, held, held_hb, *wrote)

    def run(self) -> RunResult:
        period = int(round(self.cycle_s * 1e9))
        n = self.n
        lateness = np.zeros(n)
        work = np.zeros(n)
        overruns = 0
        done = 0
        outcome, message = FINISHED, "profile finished"
        echo = True  # the outcome goes to the log too, unless the CLI prints it anyway
        loss = LinkLoss(self.lost_after)
        worst = 0.0  # largest lateness so far, for the progress line
        wrote: tuple[Setpoints, int] | None = None  # last cycle's write, if it went through
        faults = self.faults
        refused = False
        self._event("start", f"run of {n} cycles at {self.cycle_s * 1e3:g} ms "
                    f"({'real time' if self.realtime else 'as fast as possible'}) via {self.link.scheme}")
        try:
            t0, wall0 = self._begin()
            for k in range(n):
                sched = t0 + k * period
                if self.realtime:
                    self._wait_until(sched)
                start = self.clock_ns()
                late = (start - sched) / 1e9 if self.realtime else 0.0
                t_s = k * self.cycle_s
                log_ns = wall0 + (start - t0 if self.realtime else k * period)
                self._last_log_ns = log_ns
                stop = self.supervisor.lateness(k, t_s, late)
                sp = Setpoints(float(self.hoist_mA[k]), float(self.crowd_mA[k]), CTRL_ENABLE | CTRL_RUN)
                if faults is not None:
                    for kind, msg in faults.tick(t_s):
                        self._event(kind, msg, "info", t_s)
                    sp = faults.setpoints(t_s, sp)
                try:
                    stop = stop or self._read_back(k, t_s, wrote)
                    if stop is not None:
                        outcome, message = stop.outcome, stop.message
                        self._event(stop.kind, stop.message, "error", t_s)
                        break
                    wrote = None
                    self.link.write(sp)
                    if faults is not None and faults.heartbeat_frozen(t_s):
                        hb = self.link._heartbeat  # the bench's heartbeat stops: nothing new is sent
                    else:
                        hb = self.link.heartbeat()
                    fb = self.link.read()
                    wrote = (sp, hb)
                except LinkError as exc:
                    self._event("missed_cycle", f"cycle {k}: {exc}", "warning", t_s)
                    lost = loss.failed(exc)
                    if lost is not None:
                        outcome, message = lost.outcome, lost.message
                        break
                    continue
                loss.ok()
                if faults is not None:
                    fb = faults.feedback(t_s, fb)
                end = self.clock_ns()
                w = (end - start) / 1e9
                over = self.realtime and end > sched + period
                overruns += int(over)
                lateness[k], work[k] = late, w
                done = k + 1
                self._record(log_ns, k, t_s, sp, hb, fb, late, w, over)
                fault = plc_fault(t_s, fb)
                if fault is not None:
                    outcome, message = fault.outcome, fault.message
                    break
                stop, alarms = self.supervisor.feedback(
                    k, t_s, start, fb, hb, (float(self.hoist_rpm[k]), float(self.crowd_rpm[k])),
                    int(getattr(self.link, "reconnects", 0)), overrun=over)
                for a in alarms:
                    self._event(a.kind, a.message, "warning", t_s)
                if stop is not None:
                    outcome, message = stop.outcome, stop.message
                    self._event(stop.kind, stop.message, "error", t_s)
                    break
                worst = max(worst, late)
                if self.progress is not None and self.progress.enabled:
                    self.progress.update(t_s, worst * 1e3, overruns)
        except KeyboardInterrupt:
            outcome, message = INTERRUPTED, "interrupted by the operator"
        except ControlRefused as exc:
            outcome, message, refused = DEVIATION, str(exc), True
            self._event(exc.kind, message, "error")
        except LinkError as exc:
            outcome, message = (ERROR, str(exc))
        except UserError as exc:  # e.g. the recording cannot be written (disk full): its message says it
            outcome, message = ERROR, str(exc)  # all and the CLI prints it once; -vv shows the traceback
            echo = False
            log.debug("run aborted", exc_info=True)
        except Exception as exc:  # the safe stop below must happen whatever went wrong
            outcome, message = ERROR, f"{type(exc).__name__}: {exc}"
            log.exception("run aborted")
        finally:
            if self.faults is not None:
                self.faults.finish()
            if self.progress is not None:
                self.progress.update(done * self.cycle_s, worst * 1e3, overruns, force=True)
                self.progress.close()
            t_end = done * self.cycle_s
            # a refused run never wrote: it must not stop the other bench's run
            self._safe_stop(t_end, outcome, refused)
            self._event(outcome, message, end_level(outcome), t_end, echo)
        return RunResult(outcome, message, done, overruns, lateness[:done], work[:done])
