"""The runner's stop decisions outside supervision (hil/stops.py): a PLC fault ends the run in
the cycle it is read, a link is lost after the rig's count of failed cycles in a row and not
one earlier, every ending but a refused start sends the safe stop, and each kind of stop has
its own exit code."""

from __future__ import annotations

import pytest

from hil.stops import (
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
from hil.supervision import DEVIATION, LATE, Stop
from plc_interface.link import (
    STATUS_FAULT,
    STATUS_READY,
    STATUS_RUNNING,
    STATUS_STOPPED,
    STATUS_WATCHDOG,
    STATUS_WIRE_BREAK,
    Feedback,
    LinkError,
)


def fb(status: int, fault: int = 0) -> Feedback:
    return Feedback(0.0, 0.0, 0.0, 0.0, int(status), fault, 0, 0)


def test_each_kind_of_stop_has_its_own_exit_code_and_none_uses_1_or_2():
    assert EXIT_CODES == {FINISHED: 0, LINK_LOST: 3, FAULT: 4, LATE: 5, DEVIATION: 6, ERROR: 7, INTERRUPTED: 130}
    assert len(set(EXIT_CODES.values())) == len(EXIT_CODES)
    assert {FINISHED, LINK_LOST, FAULT, ERROR, INTERRUPTED} == {"finished", "link_lost", "fault", "error", "interrupted"}


@pytest.mark.parametrize("status", [STATUS_FAULT, STATUS_WATCHDOG, STATUS_FAULT | STATUS_RUNNING,
                                    STATUS_WATCHDOG | STATUS_READY | STATUS_RUNNING])
def test_a_fault_or_a_tripped_watchdog_stops_the_run(status):
    stop = plc_fault(1.234, fb(status, fault=17))
    assert stop == Stop(FAULT, FAULT, f"the PLC reported a fault at t = 1.23 s: status word 0x{int(status):04x}, "
                        "fault code 17")


@pytest.mark.parametrize("status", [0, STATUS_READY, STATUS_READY | STATUS_RUNNING, STATUS_STOPPED,
                                    STATUS_WIRE_BREAK & ~(STATUS_FAULT | STATUS_WATCHDOG)])
def test_other_status_words_are_no_fault_here(status):
    assert plc_fault(0.5, fb(status)) is None


def test_a_link_is_lost_after_n_failed_cycles_in_a_row_not_before():
    loss = LinkLoss()
    assert loss.lost_after == LOST_AFTER_CYCLES == 3
    assert loss.failed(LinkError("timeout")) is None
    assert loss.failed(LinkError("timeout")) is None
    loss.ok()  # one cycle through: the count starts again
    assert loss.failed(LinkError("a")) is None and loss.failed(LinkError("b")) is None
    assert loss.failed(LinkError("reset by peer")) == Stop(
        LINK_LOST, LINK_LOST, "link lost: 3 consecutive cycles failed, last: reset by peer")


def test_one_failed_cycle_is_a_lost_link_when_the_rig_says_one():
    assert LinkLoss(1).failed(LinkError("x")).outcome == LINK_LOST
    with pytest.raises(ValueError, match="at least 1"):
        LinkLoss(0)
    loss = LinkLoss(5)
    assert [loss.failed(LinkError("x")) is None for _ in range(5)] == [True] * 4 + [False]


class _Link:
    def __init__(self, fail: bool = False):
        self.fail, self.stops = fail, 0

    def stop(self):
        if self.fail:
            raise LinkError("no route to the PLC")
        self.stops += 1


def test_the_safe_stop_is_sent_and_said():
    link, events = _Link(), []
    assert safe_stop(link, lambda *a: events.append(a), 2.5, FAULT) is True
    assert link.stops == 1
    assert events == [("stop", "safe stop (fault): setpoints zero, drives disabled", "info", 2.5)]


def test_a_safe_stop_that_cannot_reach_the_device_is_an_error_event_not_an_exception():
    link, events = _Link(fail=True), []
    assert safe_stop(link, lambda *a: events.append(a), 1.0, LINK_LOST) is False
    assert events == [("stop", "safe stop (link_lost) could not reach the device: no route to the PLC", "error", 1.0)]


def test_a_refused_run_sends_no_stop():
    link, events = _Link(), []
    assert safe_stop(link, lambda *a: events.append(a), 0.0, DEVIATION, refused=True) is False
    assert link.stops == 0 and events == []


def test_only_a_finished_run_ends_without_an_error_event():
    assert end_level(FINISHED) == "info"
    assert {end_level(o) for o in EXIT_CODES if o != FINISHED} == {"error"}
