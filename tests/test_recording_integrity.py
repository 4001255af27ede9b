"""A recording damaged on disk: bytes flipped in chunk 2 and chunk 5 of a real recording (the
recorder's own file), a damaged record length, a damaged record outside any chunk. The reader
must check the CRCs, report the damaged span in cycles and seconds, recover every chunk after
it, and `hil report` must not say "complete, PASS" (exit 4)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.cli import main as hil_main
from logs.reader import read_recording
from logs.synthetic import record_synthetic_run, synthetic_profile

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """30 s at 10 ms: the plan, then one chunk per ~333 cycles (the recorder's 1000-message
    cap); returns (path, bytes, chunk indexes, per-chunk {topic: count})."""
    path = tmp_path_factory.mktemp("integrity") / "run.mcap"
    record_synthetic_run(path, synthetic_profile(30.0))
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {cid: c.topic for cid, c in summary.channels.items()}
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = path.read_bytes()
    per_chunk = [_chunk_counts(data, ci, topics) for ci in chunks]
    assert len(chunks) >= 10
    return path, data, chunks, per_chunk


def _chunk_counts(data: bytes, ci, topics) -> dict[str, int]:
    import io

    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    rec = next(iter(StreamReader(io.BytesIO(data[ci.chunk_start_offset : ci.chunk_start_offset + ci.chunk_length]),
                                 skip_magic=True, emit_chunks=True).records))
    assert isinstance(rec, Chunk)
    out: dict[str, int] = {}
    for r in breakup_chunk(rec):
        out[topics[r.channel_id]] = out.get(topics[r.channel_id], 0) + 1
    return out


def flipped(data: bytes, offset: int) -> bytes:
    b = bytearray(data)
    b[offset] ^= 0xFF
    return bytes(b)


def report(path: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", "report", str(path), "--out", str(out)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)


def test_an_intact_recording_passes_every_check(recording):
    path, _data, _chunks, per_chunk = recording
    rec = read_recording(path)
    assert rec.intact and not rec.damage and rec.gaps == []
    assert rec.messages_read == sum(sum(c.values()) for c in per_chunk)
    assert "complete" in rec.status_line()


@pytest.mark.parametrize("counting", ["file", "feedback"])
@pytest.mark.parametrize("chunk_no", [2, 5])
def test_a_flipped_byte_in_a_chunk_is_caught_reported_and_the_rest_recovered(recording, tmp_path, chunk_no, counting,
                                                                            capsys):
    """Chunk 2 and 5 in file order and the 2nd and 5th chunk that holds cycles (the plan's samples
    are written among the cycles, so most chunks hold some of each)."""
    path, data, chunks, per_chunk = recording
    full = read_recording(path)
    order = [i for i, c in enumerate(per_chunk) if counting == "file" or c.get("/feedback")]
    index = order[chunk_no - 1]
    ci = chunks[index]
    damaged = tmp_path / f"flip{chunk_no}.mcap"
    damaged.write_bytes(flipped(data, ci.chunk_start_offset + ci.chunk_length // 2))  # inside the compressed data
    rec = read_recording(damaged)
    assert not rec.intact and len(rec.damage) >= 1
    d = rec.damage[0]
    assert d.offset == ci.chunk_start_offset and "chunk" in d.what
    lost = per_chunk[index]
    # Exactly that chunk is lost: every chunk after it was recovered.
    assert rec.messages_read == full.messages_read - sum(lost.values())
    for topic in ("/plan", "/feedback", "/timing", "/events"):
        assert rec.count(topic) == full.count(topic) - lost.get(topic, 0), topic
    assert bool(rec.gaps) == bool(lost.get("/feedback"))
    if counting == "feedback":
        assert lost["/feedback"] > 0
    if lost.get("/feedback"):
        (gap,) = rec.gaps
        assert gap.cycles == lost["/feedback"]
        assert f"lost {gap.cycles} cycles" in rec.status_line()
        assert gap.t_to_s - gap.t_from_s == pytest.approx((gap.cycles + 1) * 0.01, abs=1e-6)
    assert "DAMAGED" in rec.status_line()
    if counting == "file":
        return  # the report on damage: the cycle cases below and the data-section case (time)
    capsys.readouterr()
    assert hil_main(["report", str(damaged), "--out", str(tmp_path / f"report{chunk_no}")]) == 4
    printed = capsys.readouterr().out
    assert "DAMAGED" in printed and "complete," not in printed
    assert "FAIL  recording.complete" in printed and "NOT A COMPLETE RECORDING (damaged): exit 4" in printed
    assert "DAMAGED" in (tmp_path / f"report{chunk_no}" / "report.html").read_text()


def test_a_damaged_record_length_resynchronises_on_the_next_chunk(recording, tmp_path):
    path, data, chunks, per_chunk = recording
    full = read_recording(path)
    ci = chunks[1]
    damaged = tmp_path / "length.mcap"
    damaged.write_bytes(flipped(data, ci.chunk_start_offset + 8))  # high byte of the record length
    rec = read_recording(damaged)
    assert rec.damage and rec.damage[0].offset == ci.chunk_start_offset
    assert rec.damage[0].end == chunks[2].chunk_start_offset  # read on at the next chunk
    assert rec.messages_read == full.messages_read - sum(per_chunk[1].values())
    assert rec.count("/feedback") == full.count("/feedback") - per_chunk[1].get("/feedback", 0)


def test_a_flipped_byte_outside_the_chunks_fails_the_data_section_crc(recording, tmp_path):
    path, data, _chunks, _per_chunk = recording
    at = data.index(b"synthetic:")  # the run metadata's link value, written outside any chunk
    damaged = tmp_path / "meta.mcap"
    damaged.write_bytes(data[:at] + b"Synthetic:" + data[at + 10:])
    rec = read_recording(damaged)
    assert any("data-section CRC" in d.what for d in rec.damage)
    assert rec.messages_read == read_recording(path).messages_read  # nothing else lost
    p = report(damaged, tmp_path / "report")  # the command as a process: no traceback, exit 4
    assert p.returncode == 4 and "DAMAGED" in p.stdout, p.stdout + p.stderr
    assert "Traceback" not in p.stderr


def test_damage_in_the_last_chunk_of_a_cut_off_file_is_reported_as_both(recording, tmp_path):
    path, data, chunks, _per_chunk = recording
    ci = chunks[-1]
    cut = tmp_path / "cut_and_flipped.mcap"
    cut.write_bytes(flipped(data, chunks[3].chunk_start_offset + chunks[3].chunk_length // 2)[: ci.chunk_start_offset + 20])
    rec = read_recording(cut)
    assert rec.truncated and rec.damage
    line = rec.status_line()
    assert "CUT OFF" in line and "DAMAGED" in line
