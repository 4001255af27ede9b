"""Every recording the rig writes is in time order: message log times never go back in the file
(what `mcap doctor --strict-message-order` checks, and what streaming readers and live viewers
need to play a file right)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from mcap.reader import make_reader

from hil.scenario import load_scenario
from hil.session import run_session
from logs.reader import read_recording
from logs.recorder import Recorder
from logs.synthetic import Response, record_synthetic_run, synthetic_profile


def out_of_order(path) -> list[tuple[str, int, int]]:
    """(topic, log time, previous log time) of each message written earlier in time than the
    message before it, in the file's own order (no index, as a streaming reader sees it)."""
    bad, last = [], None
    with open(path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            if last is not None and msg.log_time < last:
                bad.append((channel.topic, msg.log_time, last))
            last = msg.log_time if last is None else max(last, msg.log_time)
    return bad


def test_the_plan_is_written_as_the_run_reaches_it(tmp_path):
    path = tmp_path / "run.mcap"
    prof = synthetic_profile(2.0)
    record_synthetic_run(path, prof, Response(delay_cycles=1))
    assert out_of_order(path) == []
    rec = read_recording(path)
    assert rec.count("/plan") == len(prof)  # nothing of the plan lost by writing it later


def test_a_plan_handed_over_before_the_cycles_would_be_out_of_order_without_interleaving(tmp_path):
    """The check itself can fail: messages written straight through the MCAP writer with a plan
    in the future, as the recorder once did, are reported."""
    path = tmp_path / "raw.mcap"
    with Recorder(path) as rec:
        t0 = 1_000_000_000
        ch = rec._channels["/setpoint"]
        rec._writer.add_message(rec._channels["/plan"], t0 + 10_000_000, b"{}", 1)  # a future plan sample
        rec._writer.add_message(ch, t0, b"{}", 1)  # a cycle before it
    assert out_of_order(path) == [("/setpoint", t0, t0 + 10_000_000)]


def test_the_rest_of_the_plan_is_written_when_a_run_stops_early(tmp_path):
    path = tmp_path / "short.mcap"
    prof = synthetic_profile(2.0)
    with Recorder(path) as rec:
        rec.plan(prof, 10**9)
        for k in range(20):  # 0.2 s of a 2 s plan, then the run stops
            ns = 10**9 + k * 10_000_000
            rec.setpoint(ns, cycle=k, t_s=k * 0.01, hoist_setpoint_mA=4.0, crowd_setpoint_mA=4.0, control_word=3,
                         heartbeat=k)
        rec.event(10**9 + 5_000_000, "stop", "an event stamped by another clock, before the last cycle")
    assert out_of_order(path) == []
    r = read_recording(path)
    assert r.count("/plan") == len(prof) and r.count("/setpoint") == 20
    with open(path, "rb") as f:
        stop = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/events"])][-1]
    assert stop["kind"] == "stop"
    assert stop["timestamp"]["sec"] * 10**9 + stop["timestamp"]["nsec"] == 10**9 + 5_000_000  # its own time kept


@pytest.mark.parametrize("realtime", [False, True], ids=["fast", "real-time"])
def test_a_closed_loop_run_through_the_fmu_is_in_time_order(tmp_path, realtime):
    scenario = replace(load_scenario(None), realtime=realtime, duration_s=1.0 if realtime else 0.0)
    result = run_session(scenario, tmp_path, progress=False)
    assert out_of_order(result.recording) == []
    rec = read_recording(result.recording)
    assert rec.count("/plan") > 0 and rec.count("/events") >= 3
