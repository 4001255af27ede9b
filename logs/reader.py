"""Read a run recording back, including one cut off by a crash.

`read_recording(path)` streams the file record by record (docs/recording.md: the indexed reader
refuses a file without a footer). A complete file ends in a footer; a file that stops earlier
was cut off (a killed run, a full disk): everything up to the cut is kept, the cut record is
dropped and `Recording.truncated` says so. Messages become columns: one numpy array per field
(numbers as float64 with NaN for null/missing, strings as object arrays), nested objects
flattened with dots (`extra.fill_factor`), plus `log_time_ns` from the MCAP record.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson
import zstandard
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from planner.errors import UserError

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(UserError, ValueError):
    """A file that is not a readable run recording (the message names the file)."""


@dataclass
class Recording:
    path: Path
    metadata: dict[str, str]  # the `run` metadata the runner wrote
    attachments: dict[str, bytes]
    topics: dict[str, dict[str, np.ndarray]]
    truncated: bool
    messages_read: int
    metadata_records: dict[str, dict[str, str]] = field(default_factory=dict)  # every metadata record by name
    cut_reason: str = ""  # why reading stopped early, for a truncated file

    def topic(self, name: str) -> dict[str, np.ndarray]:
        return self.topics.get(name, {})

    @property
    def plan(self) -> dict[str, np.ndarray]:
        return self.topic("/plan")

    @property
    def setpoint(self) -> dict[str, np.ndarray]:
        return self.topic("/setpoint")

    @property
    def feedback(self) -> dict[str, np.ndarray]:
        return self.topic("/feedback")

    @property
    def timing(self) -> dict[str, np.ndarray]:
        return self.topic("/timing")

    @property
    def events(self) -> list[dict]:
        """The events as a list of {log_time_ns, t_s, level, kind, message}."""
        cols = self.topic("/events")
        if not cols:
            return []
        keys = [k for k in ("log_time_ns", "t_s", "level", "kind", "message") if k in cols]
        return [{k: cols[k][i] for k in keys} for i in range(len(cols["log_time_ns"]))]

    @property
    def plan_meta(self) -> dict[str, str]:
        return self.metadata_records.get("plan", {})

    def count(self, topic: str) -> int:
        cols = self.topic(topic)
        return len(cols["log_time_ns"]) if cols else 0

    @property
    def label(self) -> str:
        return self.metadata.get("label") or self.metadata.get("planner") or self.path.stem

    def status_line(self) -> str:
        """One line on completeness, for reports and the command line."""
        counts = ", ".join(f"{t} {self.count(t)}" for t in ("/plan", "/setpoint", "/feedback", "/timing", "/events"))
        if self.truncated:
            fb = self.feedback.get("t_s")
            until = f" up to t = {np.nanmax(fb):.3f} s" if fb is not None and len(fb) else ""
            return (
                f"{self.path}: CUT OFF — the recording was not finished (crash or kill); "
                f"recovered {self.messages_read} messages{until} ({counts}); {self.cut_reason}"
            )
        return f"{self.path}: complete, {self.messages_read} messages ({counts})"


def _flatten(msg: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in msg.items():
        if isinstance(v, dict):
            if prefix == "" and k == "timestamp":
                continue  # the MCAP log_time carries the same instant in full precision
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _columns(rows: list[dict], log_times: list[int]) -> dict[str, np.ndarray]:
    names: dict[str, None] = {}
    for r in rows:
        names.update(dict.fromkeys(r))
    cols: dict[str, np.ndarray] = {"log_time_ns": np.asarray(log_times, dtype=np.int64)}
    for n in names:
        vals = [r.get(n) for r in rows]
        if all(isinstance(v, str) for v in vals if v is not None) and any(isinstance(v, str) for v in vals):
            cols[n] = np.asarray(["" if v is None else v for v in vals], dtype=object)
        elif all(isinstance(v, bool) for v in vals if v is not None) and any(v is not None for v in vals):
            cols[n] = np.asarray([bool(v) for v in vals], dtype=bool)
        else:
            cols[n] = np.asarray([np.nan if v is None else v for v in vals], dtype=np.float64)
    return cols


_HEAD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")


def _chunk_records(chunk: Chunk):
    """The records of a chunk. Chunks of messages only (what `logs.recorder` writes) are parsed
    here with struct, about three times faster than the generic record reader; anything else
    goes to the `mcap` package."""
    if chunk.compression == "zstd":
        raw = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "":
        raw = chunk.data
    else:
        return breakup_chunk(chunk)
    out = []
    pos, end = 0, len(raw)
    while pos < end:
        opcode, length = _HEAD.unpack_from(raw, pos)
        if opcode != 0x05:
            return breakup_chunk(chunk)
        channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(raw, pos + 9)
        body = pos + 9 + 22
        out.append(Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                           data=raw[body : pos + 9 + length]))
        pos += 9 + length
    return out


def read_recording(path: str | Path) -> Recording:
    """Read a recording, complete or cut off. Raises RecordingError for a file that is not an
    MCAP recording at all (missing, empty, wrong magic)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(len(MAGIC))
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read recording: {exc}") from None
    if head != MAGIC:
        what = "empty file" if not head else "not an MCAP file"
        raise RecordingError(f"{path}: {what} (no MCAP magic); nothing was recorded or this is another file")

    channels: dict[int, str] = {}
    rows: dict[str, list[dict]] = {}
    times: dict[str, list[int]] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    complete = False
    cut_reason = ""
    n = 0
    with path.open("rb") as f:
        reader = StreamReader(f, emit_chunks=True, record_size_limit=path.stat().st_size + 1)

        def add(message: Message) -> None:
            nonlocal n
            topic = channels.get(message.channel_id)
            if topic is None:
                return
            try:
                msg = orjson.loads(message.data)
            except orjson.JSONDecodeError:
                log.warning("%s: skipped a %s message that is not JSON", path, topic)
                return
            rows[topic].append(_flatten(msg))
            times[topic].append(message.log_time)
            n += 1

        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    for r in _chunk_records(record):
                        if isinstance(r, Message):
                            add(r)
                        elif isinstance(r, Channel):
                            channels[r.id] = r.topic
                            rows.setdefault(r.topic, [])
                            times.setdefault(r.topic, [])
                elif isinstance(record, Message):
                    add(record)
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                    rows.setdefault(record.topic, [])
                    times.setdefault(record.topic, [])
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    attachments[record.name] = bytes(record.data)
                elif isinstance(record, Footer):
                    complete = True
        except Exception as exc:  # noqa: BLE001 - a cut record ends in struct.error, EOFError, zstd errors ...
            cut_reason = f"reading stopped at a cut record ({type(exc).__name__})"
            log.debug("%s: stream ended early: %r", path, exc)
    if not complete and not cut_reason:
        cut_reason = "the file ends without a footer"
    topics = {t: _columns(rows[t], times[t]) for t in rows if rows[t]}
    rec = Recording(
        path=path,
        metadata=metadata.get("run", {}),
        attachments=attachments,
        topics=topics,
        truncated=not complete,
        messages_read=n,
        metadata_records=metadata,
        cut_reason="" if complete else cut_reason,
    )
    if rec.truncated:
        log.info("%s", rec.status_line())
    return rec
