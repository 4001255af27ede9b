"""How a run ends: the stop decisions of the runner that are not supervision checks, and the
safe stop itself.

- A PLC fault: a status word with the fault or watchdog bit stops the run in the cycle it is read.
- A lost link: `lost_after` consecutive cycles whose I/O failed (one failed cycle is a warning).
- The safe stop: the link's `stop()` (setpoints at the range's zero, stop bit), whatever ended the
  run, except a run refused before it wrote anything (it must not stop another bench's run).
- The exit code says which kind of stop it was (docs/supervision.md). 1 is a finished run whose
  comparison failed and 2 a user error (the CLI's), so no stop of a run uses them.

hil/runner.py calls these; hil/supervision.py holds the per-cycle supervision checks.
"""

from __future__ import annotations

from hil.supervision import DEVIATION, LATE, Stop
from plc_interface.link import STATUS_FAULT, STATUS_WATCHDOG, Feedback, LinkError

FINISHED = "finished"
INTERRUPTED = "interrupted"
LINK_LOST = "link_lost"
FAULT = "fault"
ERROR = "error"

EXIT_CODES = {FINISHED: 0, LINK_LOST: 3, FAULT: 4, LATE: 5, DEVIATION: 6, ERROR: 7, INTERRUPTED: 130}

LOST_AFTER_CYCLES = 3  # consecutive failed cycles that are a lost link


def plc_fault(t_s: float, fb: Feedback) -> Stop | None:
    """A PLC that reports a fault or a tripped watchdog ends the run now."""
    if fb.status_word & (STATUS_FAULT | STATUS_WATCHDOG):
        return Stop(FAULT, FAULT, f"the PLC reported a fault at t = {t_s:.2f} s: status word "
                    f"0x{fb.status_word:04x}, fault code {fb.fault_code}")
    return None


class LinkLoss:
    """Counts consecutive failed cycles; `lost_after` of them in a row are a lost link."""

    def __init__(self, lost_after: int = LOST_AFTER_CYCLES):
        if lost_after < 1:
            raise ValueError(f"lost_after must be at least 1 cycle, got {lost_after}")
        self.lost_after = lost_after
        self.missed = 0

    def failed(self, exc: Exception) -> Stop | None:
        """One more failed cycle: a Stop once the link counts as lost, else None (go on)."""
        self.missed += 1
        if self.missed >= self.lost_after:
            return Stop(LINK_LOST, LINK_LOST, f"link lost: {self.missed} consecutive cycles failed, last: {exc}")
        return None

    def ok(self) -> None:
        """A cycle whose I/O went through: the count starts again."""
        self.missed = 0


def safe_stop(link, event, t_s: float, why: str, *, refused: bool = False) -> bool:
    """Zero setpoints and the stop bit through `link.stop()`, said as an event
    (`event(kind, message, level, t_s)`). A refused run writes nothing. Never raises a
    LinkError: a device that cannot be reached is an error event. True if the stop went out."""
    if refused:
        return False
    try:
        link.stop()
    except LinkError as exc:
        event("stop", f"safe stop ({why}) could not reach the device: {exc}", "error", t_s)
        return False
    event("stop", f"safe stop ({why}): setpoints zero, drives disabled", "info", t_s)
    return True


def end_level(outcome: str) -> str:
    """The level of the event that ends a run: only a finished run is not an error."""
    return "info" if outcome == FINISHED else "error"
