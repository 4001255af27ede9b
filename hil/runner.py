"""The fixed-cycle runner: streams a setpoint profile through a link and records every cycle.

One monotonic clock and an absolute schedule: cycle k starts at t0 + k·cycle, so lateness never
accumulates into drift. Real time sleeps to each start (the last ~0.2 ms spun for precision);
as fast as possible (lock-step) is allowed only when the link's plant is simulated and advances
with each write.

Per cycle: write the profile's setpoints (interpolated onto the runner's cycle), send the
heartbeat, read the feedback, record /setpoint, /feedback and /timing. Safe start: fault reset
if needed, enable with zero setpoints until the PLC reports ready, then run. Safe stop (zero
setpoints, stop bit) at the end, on Ctrl-C, on an exception, on a PLC fault and on link loss
(three consecutive failed cycles, or a PLC cycle counter frozen for longer than the rig's
watchdog time).
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field

import numpy as np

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
)

log = logging.getLogger(__name__)

FINISHED = "finished"
INTERRUPTED = "interrupted"
LINK_LOST = "link_lost"
FAULT = "fault"
ERROR = "error"

EXIT_CODES = {FINISHED: 0, FAULT: 1, ERROR: 1, LINK_LOST: 3, INTERRUPTED: 130}

SPIN_NS = 200_000  # the last 0.2 ms before a cycle start is spun, not slept


class RunnerError(LinkError):
    """The run could not start or had to stop (the message says why)."""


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
        lost_after_cycles: int = 3,
        enable_timeout_s: float = 2.0,
        zero_mA: float = 0.0,
        on_run_start=None,
        progress: bool = True,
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
        self.link, self.profile = link, profile
        self.cycle_s, self.realtime = cycle_s, realtime
        self.rec = recorder or _NullRecorder()
        self.watchdog_s, self.lost_after = watchdog_s, lost_after_cycles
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

    def _safe_stop(self, t_s: float, why: str) -> None:
        try:
            self.link.stop()
            self._event("stop", f"safe stop ({why}): setpoints zero, drives disabled", t_s=t_s)
        except LinkError as exc:
            self._event("stop", f"safe stop ({why}) could not reach the device: {exc}", "error", t_s)

    def _start(self) -> None:
        """Fault reset if needed, enable with zero setpoints until ready (on the cycle schedule)."""
        period = int(round(self.cycle_s * 1e9))  # as in run(): one schedule, one rounding
        t0 = self.clock_ns()
        z = self.zero_mA
        fb = self.link.read()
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
                    f"(status word 0x{fb.status_word:04x}, fault code {fb.fault_code})"
                )
        self._event("enabled", f"drives enabled after {k} cycle(s); running")

    # -- the loop --------------------------------------------------------------------------------
    def run(self) -> RunResult:
        period = int(round(self.cycle_s * 1e9))
        n = self.n
        lateness = np.zeros(n)
        work = np.zeros(n)
        overruns = 0
        done = 0
        outcome, message = FINISHED, "profile finished"
        echo = True  # the outcome goes to the log too, unless the CLI prints it anyway
        rec = self.rec
        missed = 0
        worst = 0.0  # largest lateness so far, for the progress line
        last_counter, counter_since = None, 0
        self._event("start", f"run of {n} cycles at {self.cycle_s * 1e3:g} ms "
                    f"({'real time' if self.realtime else 'as fast as possible'}) via {self.link.scheme}")
        try:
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
            for k in range(n):
                sched = t0 + k * period
                if self.realtime:
                    self._wait_until(sched)
                start = self.clock_ns()
                late = (start - sched) / 1e9 if self.realtime else 0.0
                t_s = k * self.cycle_s
                log_ns = wall0 + (start - t0 if self.realtime else k * period)
                self._last_log_ns = log_ns
                sp = Setpoints(float(self.hoist_mA[k]), float(self.crowd_mA[k]), CTRL_ENABLE | CTRL_RUN)
                try:
                    hb, fb = self._cycle_io(sp)
                except LinkError as exc:
                    missed += 1
                    self._event("missed_cycle", f"cycle {k}: {exc}", "warning", t_s)
                    if missed >= self.lost_after:
                        outcome = LINK_LOST
                        message = f"link lost: {missed} consecutive cycles failed, last: {exc}"
                        break
                    continue
                missed = 0
                end = self.clock_ns()
                w = (end - start) / 1e9
                over = self.realtime and end > sched + period
                overruns += int(over)
                lateness[k], work[k] = late, w
                done = k + 1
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
                if fb.status_word & (STATUS_FAULT | STATUS_WATCHDOG):
                    outcome = FAULT
                    message = (f"the PLC reported a fault at t = {t_s:.2f} s: status word "
                               f"0x{fb.status_word:04x}, fault code {fb.fault_code}")
                    break
                if self.realtime:
                    # A PLC whose cycle counter stops is not running its logic, even if it answers.
                    if fb.cycle_counter != last_counter:
                        last_counter, counter_since = fb.cycle_counter, start
                    elif (start - counter_since) / 1e9 > max(self.watchdog_s, 3 * self.cycle_s):
                        outcome = LINK_LOST
                        message = (f"link lost: the PLC cycle counter has not changed for "
                                   f"{(start - counter_since) / 1e9:.3f} s")
                        break
                worst = max(worst, late)
                if self.progress is not None and self.progress.enabled:
                    self.progress.update(t_s, worst * 1e3, overruns)
        except KeyboardInterrupt:
            outcome, message = INTERRUPTED, "interrupted by the operator"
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
            if self.progress is not None:
                self.progress.update(done * self.cycle_s, worst * 1e3, overruns, force=True)
                self.progress.close()
            t_end = done * self.cycle_s
            self._safe_stop(t_end, outcome)
            level = "info" if outcome == FINISHED else "error"
            self._event(outcome, message, level, t_end, echo)
        return RunResult(outcome, message, done, overruns, lateness[:done], work[:done])
