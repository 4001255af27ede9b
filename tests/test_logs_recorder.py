"""Recording a run to MCAP and reading it back, complete, cut off, or killed mid-way."""

from __future__ import annotations

import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hil.cli import main as hil_main
from logs.reader import RecordingError, read_recording
from logs.recorder import Recorder, RecorderError
from logs.schemas import SCHEMAS, TOPICS
from logs.synthetic import Response, record_synthetic_run, synthetic_profile

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    record_synthetic_run(path, synthetic_profile(3.0), Response(delay_cycles=1), metadata={"git_revision": "abc123"},
                         events=((1.5, "warning", "missed_cycle", "cycle 150 read timed out"),))
    return path


def test_round_trip_keeps_every_message_field_and_attachment(run_file):
    rec = read_recording(run_file)
    prof = synthetic_profile(3.0)
    n = len(prof)
    assert not rec.truncated
    assert [rec.count(t) for t in TOPICS] == [n, n, n, n, 3]
    assert rec.metadata["git_revision"] == "abc123" and rec.metadata["planner"] == "synthetic"
    assert float(rec.plan_meta["fill_factor"]) == pytest.approx(prof.meta["fill_factor"])
    assert set(rec.attachments) == {"rig.toml", "setpoints.csv"}
    assert rec.attachments["setpoints.csv"].decode().splitlines()[0].startswith("time_s,hoist_setpoint_mA")
    np.testing.assert_allclose(rec.plan["hoist_speed_rpm"], prof["hoist_speed_rpm"])
    np.testing.assert_allclose(rec.plan["volume_m3"], prof["volume_m3"])  # extra profile columns kept
    np.testing.assert_allclose(rec.feedback["t_s"], prof.time_s)
    assert rec.feedback["extra.fill_factor"][-1] == pytest.approx(prof["fill_factor"][-2])  # one cycle late
    assert rec.timing["overrun"].dtype == bool
    kinds = [e["kind"] for e in rec.events]
    assert kinds == ["start", "missed_cycle", "finished"]
    assert rec.events[1]["level"] == "warning" and rec.events[1]["t_s"] == pytest.approx(1.5)


def test_plan_log_time_is_run_start_plus_t_and_timestamp_matches(run_file):
    with open(run_file, "rb") as f:
        reader = make_reader(f)  # a finished file has a summary an indexed reader accepts
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == set(TOPICS)
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        plan = [(m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages(topics=["/plan"])]
    start = plan[0][0]
    for log_time, msg in plan[::50]:
        assert msg["timestamp"]["sec"] * 1_000_000_000 + msg["timestamp"]["nsec"] == log_time
        assert log_time - start == pytest.approx(msg["t_s"] * 1e9, abs=2)


def test_nan_and_numpy_values_are_written_as_null_and_read_as_nan(tmp_path):
    path = tmp_path / "nan.mcap"
    with Recorder(path, {"k": 1}) as rec:
        rec.feedback(10, cycle=np.int64(0), t_s=0.0, hoist_speed_rpm=float("nan"), crowd_speed_rpm=np.float32(2.5),
                     hoist_force_N=math.inf, crowd_force_N=1.0, status_word=1, fault_code=0, heartbeat_echo=0,
                     cycle_counter=0, extra={"volume_m3": np.nan})
    with open(path, "rb") as f:
        raw = [m.data for _, _, m in make_reader(f).iter_messages()]
    text = raw[0].decode()
    assert "NaN" not in text and "Infinity" not in text
    msg = json.loads(text)
    assert msg["hoist_speed_rpm"] is None and msg["hoist_force_N"] is None and msg["extra"]["volume_m3"] is None
    rec = read_recording(path)
    assert math.isnan(rec.feedback["hoist_speed_rpm"][0]) and rec.feedback["crowd_speed_rpm"][0] == 2.5
    assert rec.metadata == {"k": "1"}  # metadata values are strings in MCAP


def test_schemas_allow_null_numbers_and_describe_every_field():
    fb = SCHEMAS["/feedback"]
    assert fb["type"] == "object"
    assert "null" in fb["properties"]["hoist_speed_rpm"]["type"]
    assert set(fb["required"]) >= {"timestamp", "t_s", "hoist_speed_rpm", "status_word", "extra"}
    assert SCHEMAS["/events"]["properties"]["level"]["enum"] == ["info", "warning", "error"]


def test_exception_inside_the_run_still_finishes_the_file_and_says_why(tmp_path):
    path = tmp_path / "boom.mcap"
    with pytest.raises(RuntimeError), Recorder(path, {}) as rec:
        rec.timing(5, cycle=0, scheduled_s=0.0, lateness_s=0.0, write_rtt_s=0.0, read_rtt_s=0.0, work_s=0.0, overrun=False)
        raise RuntimeError("inverter exploded")
    rec = read_recording(path)
    assert not rec.truncated
    assert rec.events[-1]["kind"] == "interrupted" and "inverter exploded" in rec.events[-1]["message"]
    assert rec.events[-1]["level"] == "error"
    with pytest.raises(RecorderError):
        Recorder(tmp_path / "boom.mcap" / "sub.mcap", {})  # a file where a folder should be


def test_bad_event_level_is_refused(tmp_path):
    with Recorder(tmp_path / "e.mcap") as rec, pytest.raises(ValueError, match="level"):
        rec.event(1, "fault", "x", level="panic")


def test_file_cut_at_any_point_reads_what_precedes_the_cut(tmp_path, run_file):
    data = run_file.read_bytes()
    full = read_recording(run_file).messages_read
    previous = -1
    for frac in (0.05, 0.3, 0.6, 0.9, 0.999):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        rec = read_recording(cut)
        assert rec.truncated and "CUT OFF" in rec.status_line()
        assert previous <= rec.messages_read <= full
        previous = rec.messages_read
    assert previous == full  # only the summary was cut: every message is still there


def test_not_a_recording_is_a_clear_error(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="empty"):
        read_recording(empty)
    other = tmp_path / "other.mcap"
    other.write_text("time_s,hoist\n")
    with pytest.raises(RecordingError, match="not an MCAP"):
        read_recording(other)
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "missing.mcap")
    assert hil_main(["report", str(other)]) == 2


def test_sigkilled_run_keeps_everything_flushed_and_report_says_cut_off(tmp_path, capsys):
    out = tmp_path / "killed.mcap"
    progress = tmp_path / "progress.txt"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # 60 s of plan played at 1/20 of real time (3 s of wall time), flushed every 0.2 s.
    proc = subprocess.Popen(
        [sys.executable, "-m", "logs.synthetic", str(out), "--duration", "60", "--realtime-factor", "0.05",
         "--flush-interval", "0.2", "--progress", str(progress)],
        cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            lines = progress.read_text().splitlines() if progress.exists() else []
            # Kill once 300 cycles (with the plan rows written as the run reaches them) are on disk.
            done = [int(x.split()[0]) for x in lines if len(x.split()) == 2]  # a line being written is skipped
            if done and done[-1] > 5 * 300:
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        else:
            pytest.fail("the recording subprocess did not flush in time")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    on_disk, _cycles = progress.read_text().splitlines()[-1].split()
    rec = read_recording(out)
    assert rec.truncated
    assert rec.messages_read >= int(on_disk)  # everything that had reached the disk
    assert 0 < rec.count("/feedback") < 6001
    # The plan is written as the run's clock reaches it: it covers the recorded cycles; the
    # whole table is in the attachment written before the first cycle.
    assert rec.plan["t_s"][-1] >= rec.feedback["t_s"][-1]
    assert rec.attachments["setpoints.csv"].decode().count("\n") == 6001 + 1
    capsys.readouterr()
    rc = hil_main(["report", str(out), "--out", str(tmp_path / "report")])
    printed = capsys.readouterr().out
    assert rc == 4  # a cut-off run is not a pass: its own exit code
    assert "CUT OFF" in printed and "FAIL  recording.complete" in printed
    html = (tmp_path / "report" / "report.html").read_text()
    assert "CUT OFF" in html


def test_writer_indexes_point_at_the_messages_and_the_crcs_hold(run_file):
    """Check the file against the MCAP spec independently of the writer: every Message Index
    entry points at a message record with that log time inside its decompressed chunk, entries
    are sorted by log time, chunk and summary CRCs match."""
    import struct
    import zlib

    import zstandard
    from mcap.records import Chunk, Footer, MessageIndex
    from mcap.stream_reader import StreamReader

    data = run_file.read_bytes()
    records = list(StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records)
    chunks = [r for r in records if isinstance(r, Chunk)]
    indexes = [r for r in records if isinstance(r, MessageIndex)]
    assert chunks and indexes
    checked = 0
    # Message indexes follow their chunk; walk them in file order.
    current = None
    for r in records:
        if isinstance(r, Chunk):
            current = zstandard.ZstdDecompressor().decompress(r.data, max_output_size=r.uncompressed_size)
            assert zlib.crc32(current) == r.uncompressed_crc
        elif isinstance(r, MessageIndex):
            times = [t for t, _ in r.records]
            assert times == sorted(times)
            for log_time, offset in r.records:
                opcode, _length, channel, _seq, t = struct.unpack_from("<BQHIQ", current, offset)
                assert (opcode, channel, t) == (0x05, r.channel_id, log_time)
                checked += 1
    assert checked == read_recording(run_file).messages_read
    footer = next(r for r in records if isinstance(r, Footer))
    footer_pos = len(data) - 8 - (1 + 8 + 8 + 8 + 4)
    assert zlib.crc32(data[footer.summary_start : footer_pos + 1 + 8 + 8 + 8]) == footer.summary_crc
    # An indexed reader filtering by topic (as Foxglove does) finds the messages through them.
    with open(run_file, "rb") as f:
        fb = list(make_reader(f).iter_messages(topics=["/feedback"], log_time_order=True))
    assert len(fb) == read_recording(run_file).count("/feedback")


class _FullDisk:
    def write(self, data):
        raise OSError(28, "No space left on device")

    def flush(self):
        pass


def test_a_full_disk_in_the_writer_thread_surfaces_as_a_recorder_error(tmp_path):
    rec = Recorder(tmp_path / "full.mcap", {}, flush_interval_s=1e9, flush_max_messages=10**9)
    rec._writer._out = _FullDisk()  # the disk fills up after the start of the run
    rec.event(1, "start", "go")  # flushes: the chunk goes to the writer thread, which fails
    with pytest.raises(RecorderError, match="No space left"):
        for k in range(200):  # the error shows at the first flush after the thread met it
            time.sleep(0.01)
            rec.event(k + 2, "x", "y")
    rec._writer._out = rec._file
    rec._finished = True
    rec._file.close()


def test_a_disk_full_when_the_summary_is_written_is_a_recorder_error_and_the_file_is_closed(tmp_path):
    path = tmp_path / "full_at_end.mcap"
    with pytest.raises(RecorderError, match=r"full_at_end\.mcap: cannot write recording: .*No space left"):
        with Recorder(path, {}, flush_interval_s=1e9, flush_max_messages=10**9) as rec:
            rec.timing(5, cycle=0, scheduled_s=0.0, lateness_s=0.0, write_rtt_s=0.0, read_rtt_s=0.0, work_s=0.0,
                       overrun=False)
            rec._writer._out = _FullDisk()  # the last chunk and the summary cannot be written
    assert rec._file.closed
