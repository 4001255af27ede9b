"""Supervision: what the runner checks every cycle, as a commissioning engineer would.

The runner hands each cycle's feedback to `Supervisor.check()`; a deviation that persists is a
`Stop` (the runner then stops safely and exits with the stop's code), a passing one is an alarm
event. The whole reaction table is in docs/supervision.md. Each check runs every cycle, so a
deviation is seen in the cycle it first shows and stops the run after at most
`supervision.deviation_cycles` (<= 3) cycles; lateness beyond its budget stops the cycle it is
measured in.

Checks:
- PLC mode: a PLC that reports REMOTE (status bit 6: it accepts the bench's commands) must keep
  reporting it; with `require_remote` a run does not start without it. A PLC that never reports
  the bit (the core map does not need it) is not checked, unless `require_remote` says it must.
- PLC state: after the run bit is sent, the status word must say RUNNING and not STOPPED.
- Heartbeat echo: the PLC must echo a heartbeat the bench sent recently (a second writer or a
  PLC that no longer sees the bench shows here).
- Cycle counter: it must change (a PLC that answers but does not scan), and not run backwards
  (a PLC restarted under the run).
- Setpoints read back (links that can read their holding registers): what the PLC holds must be
  what this bench wrote the cycle before; anything else is a second writer.
- Lateness: a cycle that starts later than `supervision.lateness_budget_s` behind its schedule.
- Tracking (alarm only): actual motor speed farther than `tracking_alarm_rpm` from the plan for
  longer than `tracking_alarm_s`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Annotated

from pydantic import Field

from planner.params import Section
from plc_interface.link import STATUS_RUNNING, STATUS_STOPPED, Feedback, Setpoints, Status

# Outcomes of a run a supervision check can cause (hil/runner.py holds the others).
LATE = "late"
DEVIATION = "deviation"
# Overruns are alarmed at most this often (every one is in /timing): an expected overrun alarm
# may come up to this long after the fault, when a stray overrun just before it was alarmed.
OVERRUN_ALARM_INTERVAL_S = 1.0


class Supervision(Section):
    """Per-cycle supervision of a run (docs/supervision.md)."""

    lateness_budget_s: Annotated[float, Field(gt=0, le=60)]
    deviation_cycles: Annotated[int, Field(ge=1, le=3)]
    readback: bool
    tracking_alarm_rpm: Annotated[float, Field(gt=0)]
    tracking_alarm_s: Annotated[float, Field(ge=0, le=600)]
    require_remote: bool = False  # the PLC must report REMOTE (status bit 6) for a run to start


@dataclass(frozen=True)
class Stop:
    """A supervised deviation that ends the run: outcome (exit code), event kind, message."""

    outcome: str
    kind: str
    message: str


@dataclass(frozen=True)
class Alarm:
    """A deviation worth an event that does not stop the run."""

    kind: str
    message: str


def _behind(sent: int, echo: int) -> int:
    """How many heartbeats `echo` is behind `sent` (16-bit counters, wrap-around)."""
    return (int(sent) - int(echo)) & 0xFFFF


class Supervisor:
    """The per-cycle checks of one run (state is kept between cycles)."""

    def __init__(self, cfg: Supervision, *, cycle_s: float, plc_cycle_s: float, watchdog_s: float,
                 realtime: bool, codec=None):
        self.cfg = cfg
        self.cycle_s, self.realtime = cycle_s, realtime
        self.watchdog_s = watchdog_s
        self.codec = codec  # to compare setpoints read back in register units (None: in mA)
        # A PLC scans on its own clock (and a loaded one late): its echo may be some of our
        # heartbeats old. Older than the watchdog time (at least 3 cycles) is a PLC that does not
        # see this bench: its own watchdog would have tripped, unless another writer feeds it.
        self.echo_lag = max(3, math.ceil(plc_cycle_s / cycle_s) + 2, math.ceil(watchdog_s / cycle_s))
        self._count: dict[str, int] = {}
        self._counter: int | None = None
        self._counter_since_ns = 0
        self._tracking_alarmed = False
        self._reconnects = 0
        self._seen_running = False
        self._remote_seen = False  # the PLC has reported REMOTE: it has the bit, so losing it counts
        self._echo_seen = False
        self._no_echo_said = False
        self._not_running: deque[bool] = deque(maxlen=3 * cfg.deviation_cycles)
        self._overruns = 0
        self._overrun_alarm_s = -math.inf
        self._err2 = 0.0  # running mean of the squared tracking error (rpm^2)

    # -- helpers --------------------------------------------------------------------------------
    def _persist(self, kind: str, deviating: bool) -> int:
        """Consecutive cycles `kind` has deviated (0 once it stops)."""
        n = self._count.get(kind, 0) + 1 if deviating else 0
        self._count[kind] = n
        return n

    def _same_setpoint(self, a_mA: float, b_mA: float) -> bool:
        if self.codec is not None:
            return self.codec.setpoint_to_register(a_mA) == self.codec.setpoint_to_register(b_mA)
        return abs(a_mA - b_mA) <= 0.0011  # one microamp of the register plus rounding

    # -- the checks -----------------------------------------------------------------------------
    def start_mode(self, fb: Feedback) -> Stop | None:
        """Before the first write: a PLC that does not accept the bench's commands is not driven."""
        if fb.status_word & Status.REMOTE:
            self._remote_seen = True
            return None
        if self.cfg.require_remote:
            return Stop(DEVIATION, "plc_mode", f"the PLC is not in remote mode (status word 0x{fb.status_word:04x}, "
                        "REMOTE clear): it does not accept this bench's commands (supervision.require_remote); "
                        "this run writes nothing")
        return None

    def _plc_mode(self, k: int, t_s: float, fb: Feedback) -> Stop | None:
        """The PLC's mode switch went to local under the run: an operator has the machine now.
        One cycle is enough: a second writer cannot clear the bit, only the PLC's own switch."""
        if fb.status_word & Status.REMOTE:
            self._remote_seen = True
            return None
        if self._remote_seen or self.cfg.require_remote:
            return Stop(DEVIATION, "plc_mode", f"cycle {k}: the PLC left remote mode at t = {t_s:.3f} s (status "
                        f"word 0x{fb.status_word:04x}, REMOTE clear): it no longer accepts this bench's commands")
        return None

    def lateness(self, k: int, t_s: float, late_s: float) -> Stop | None:
        """Before cycle k's I/O: a run further behind its schedule than the budget stops now."""
        if self.realtime and late_s > self.cfg.lateness_budget_s:
            return Stop(LATE, "lateness", f"cycle {k} at t = {t_s:.3f} s started {late_s * 1e3:.1f} ms behind its "
                        f"schedule, over the lateness budget of {self.cfg.lateness_budget_s * 1e3:g} ms "
                        "(supervision.lateness_budget_s): the dig would run at the wrong time")
        return None

    def readback(self, k: int, held: Setpoints, held_hb: int, wrote: Setpoints, wrote_hb: int) -> Stop | None:
        """What the PLC holds at the start of cycle k against what this bench wrote in cycle k-1.
        The heartbeat we wrote is `wrote_hb` or the one before it (links differ in when the new
        value goes on the wire)."""
        diffs = []
        if not self._same_setpoint(held.hoist_setpoint_mA, wrote.hoist_setpoint_mA):
            diffs.append(f"hoist setpoint {held.hoist_setpoint_mA:.3f} mA (wrote {wrote.hoist_setpoint_mA:.3f})")
        if not self._same_setpoint(held.crowd_setpoint_mA, wrote.crowd_setpoint_mA):
            diffs.append(f"crowd setpoint {held.crowd_setpoint_mA:.3f} mA (wrote {wrote.crowd_setpoint_mA:.3f})")
        if int(held.control_word) != int(wrote.control_word):
            diffs.append(f"control word 0x{int(held.control_word):04x} (wrote 0x{int(wrote.control_word):04x})")
        if _behind(wrote_hb, held_hb) > 1:
            diffs.append(f"heartbeat {held_hb} (wrote {wrote_hb})")
        if diffs:
            return Stop(DEVIATION, "second_writer", f"cycle {k}: the PLC holds {', '.join(diffs)}: another "
                        "client writes this PLC's command registers")
        return None

    def feedback(self, k: int, t_s: float, now_ns: int, fb: Feedback, sent_hb: int,
                 planned_rpm: tuple[float, float], reconnects: int, overrun: bool = False
                 ) -> tuple[Stop | None, list[Alarm]]:
        """After cycle k's read: reconnects, overruns, PLC mode and state, heartbeat echo, cycle counter,
        tracking; the first check that stops the run wins."""
        alarms: list[Alarm] = []
        self._reconnect(k, reconnects, alarms)
        self._overrun(k, t_s, overrun, alarms)
        stop = (self._plc_mode(k, t_s, fb) or self._plc_state(k, t_s, fb, alarms)
                or self._heartbeat_echo(k, t_s, fb, sent_hb, alarms)
                or self._cycle_counter(k, t_s, now_ns, fb.cycle_counter, alarms))
        if stop is None:
            self._tracking(k, t_s, fb, planned_rpm, alarms)
        return stop, alarms

    def _reconnect(self, k: int, reconnects: int, alarms: list[Alarm]) -> None:
        if reconnects > self._reconnects:
            alarms.append(Alarm("reconnect", f"cycle {k}: the link reconnected ({reconnects} so far)"))
            self._reconnects = reconnects

    def _overrun(self, k: int, t_s: float, overrun: bool, alarms: list[Alarm]) -> None:
        """An alarm at most once a second: every overrun is counted in /timing anyway."""
        if not overrun:
            return
        self._overruns += 1
        if t_s - self._overrun_alarm_s >= OVERRUN_ALARM_INTERVAL_S:
            self._overrun_alarm_s = t_s
            alarms.append(Alarm("overrun", f"cycle {k}: the cycle's work ran into the next cycle "
                                f"({self._overruns} overrun(s) so far)"))

    def _plc_state(self, k: int, t_s: float, fb: Feedback, alarms: list[Alarm]) -> Stop | None:
        n = self.cfg.deviation_cycles
        running = bool(fb.status_word & STATUS_RUNNING) and not fb.status_word & STATUS_STOPPED
        self._seen_running = self._seen_running or running
        # Entering RUNNING takes the PLC a scan or two after the run bit; until it has, only a
        # PLC that is still not running after the watchdog time is a deviation.
        settling = not self._seen_running and t_s <= max(self.watchdog_s, n * self.cycle_s)
        deviating = not running and not settling
        # Counted over the last 3n cycles, not only in a row: a second writer's STOP and this
        # bench's RUN alternate in the PLC, so its state flickers rather than staying stopped.
        self._not_running.append(deviating)
        c = sum(self._not_running)
        if deviating and c == 1:
            alarms.append(Alarm("plc_not_running", f"cycle {k}: status word 0x{fb.status_word:04x} is not RUNNING"))
        if c >= n:
            return Stop(DEVIATION, "plc_not_running", f"the PLC left RUNNING at t = {t_s:.3f} s: status word "
                        f"0x{fb.status_word:04x}, not RUNNING in {c} of the last {len(self._not_running)} cycles "
                        f"(fault code {fb.fault_code})")
        return None

    def _heartbeat_echo(self, k: int, t_s: float, fb: Feedback, sent_hb: int, alarms: list[Alarm]) -> Stop | None:
        behind = _behind(sent_hb, fb.heartbeat_echo)
        stale = behind > self.echo_lag
        self._echo_seen = self._echo_seen or not stale
        if not self._echo_seen:
            # The first cycles may still show the heartbeat a previous run left in the PLC; a
            # device that never echoes (CANopen drives without the echo object) is said once.
            # Its own watchdog and the other checks still stand.
            if t_s > max(self.watchdog_s, self.cfg.deviation_cycles * self.cycle_s) and not self._no_echo_said:
                self._no_echo_said = True
                alarms.append(Alarm("heartbeat_echo", f"cycle {k}: the device has not echoed any heartbeat of this "
                                    f"run (echo {fb.heartbeat_echo}): heartbeat-echo supervision off for this run"))
            return None
        c = self._persist("heartbeat_echo", stale)
        if c == 1:
            alarms.append(Alarm("heartbeat_echo", f"cycle {k}: heartbeat echo {fb.heartbeat_echo} is {behind} behind "
                                f"the {sent_hb} sent"))
        if c >= self.cfg.deviation_cycles:
            return Stop(DEVIATION, "heartbeat_echo", f"the PLC echoes heartbeat {fb.heartbeat_echo} while this bench "
                        f"sent {sent_hb} ({c} cycles): it does not see this bench's heartbeat")
        return None

    def _cycle_counter(self, k: int, t_s: float, now_ns: int, counter: int, alarms: list[Alarm]) -> Stop | None:
        if self._counter is not None and counter != self._counter and _behind(counter, self._counter) > 0x8000:
            alarms.append(Alarm("plc_counter_backwards", f"cycle {k}: PLC cycle counter went back from "
                                f"{self._counter} to {counter} (PLC restarted?)"))
        if counter != self._counter:
            self._counter, self._counter_since_ns = counter, now_ns
            return None
        if not self.realtime:
            return None  # a lock-step plant scans when it is written: its counter is ours
        frozen_s = (now_ns - self._counter_since_ns) / 1e9
        # Tolerant of a PLC's jitter: frozen longer than the watchdog time (and 3 cycles).
        if frozen_s > max(self.watchdog_s, 3 * self.cycle_s):
            return Stop(DEVIATION, "plc_counter_frozen", f"the PLC cycle counter has not changed for {frozen_s:.3f} s "
                        f"(stuck at {counter} at t = {t_s:.3f} s): the PLC answers but does not scan")
        return None

    def _tracking(self, k: int, t_s: float, fb: Feedback, planned_rpm: tuple[float, float],
                  alarms: list[Alarm]) -> None:
        """RMS speed error over about tracking_alarm_s (an exponential mean): an offset, a stuck
        or a noisy signal all raise it; a single bad sample does not."""
        err = max(abs(fb.hoist_speed_rpm - planned_rpm[0]), abs(fb.crowd_speed_rpm - planned_rpm[1]))
        window = max(self.cfg.tracking_alarm_s, self.cycle_s)
        alpha = min(1.0, self.cycle_s / window)
        self._err2 += alpha * (err * err - self._err2)
        rms = math.sqrt(self._err2)
        if rms > self.cfg.tracking_alarm_rpm and t_s >= window and not self._tracking_alarmed:
            self._tracking_alarmed = True  # once per episode, not once per cycle
            alarms.append(Alarm("tracking", f"cycle {k}: motor speed {rms:.0f} rpm RMS off the plan over "
                                f"{window:g} s (hoist {fb.hoist_speed_rpm:.0f}/{planned_rpm[0]:.0f}, crowd "
                                f"{fb.crowd_speed_rpm:.0f}/{planned_rpm[1]:.0f} rpm)"))
        elif rms < 0.5 * self.cfg.tracking_alarm_rpm:
            self._tracking_alarmed = False  # back on track: a later episode alarms again
