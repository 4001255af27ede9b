"""Read a run recording back: complete, cut off by a crash, or damaged on disk.

`read_recording(path)` walks the file record by record itself (the indexed reader refuses a file
without a footer, and the generic stream reader stops at the first bad byte) and checks what the
MCAP format lets it check:

- every chunk's CRC (of its decompressed records) and that it decompresses at all;
- the data-section CRC in the Data End record, and the summary CRC in the footer;
- record lengths and opcodes: a record that does not parse, or a length that points nowhere, is
  damage, and reading **resynchronises on the next chunk** (found by its zstd frame) instead of
  giving up on the rest of the file.

A damaged chunk is dropped whole (its messages cannot be trusted) and listed in
`Recording.damage` with its byte span and message times; the cycles missing from `/feedback`
give the span lost in cycles and seconds (`Recording.gaps`). A file that ends early (a killed
run, a full disk) keeps everything up to the cut and says `truncated`. `Recording.intact` is
true only for a finished file without damage.

Memory: messages are decoded a chunk at a time into column pieces (no dict per message is kept),
so a recording costs its columns, not its JSON. `fields` keeps only the named columns of each
topic. `spill` writes the columns to temporary files instead (`logs.columns.SpillColumn`, read back a
block at a time): memory then stays the same whatever the run's length, which is how `hil
report` reads (an hour at 1 kHz in about 220 MB, benchmarks/bench_report.py). Messages may
come in any order in the file; the columns keep file order.

Columns: one numpy array per field (numbers as float64 with NaN for null/missing, strings as
object arrays, booleans as bool), nested objects flattened with dots (`extra.fill_factor`), plus
`log_time_ns` from the MCAP record.
"""

from __future__ import annotations

import logging
import struct
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Metadata, Statistics

from logs.columns import SpillColumn, SpillDir, nan_extrema, pieces
from planner.errors import UserError

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
ZSTD_FRAME = b"\x28\xb5\x2f\xfd"

OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x09, 0x0C, 0x0F
KNOWN_OPCODES = frozenset(range(0x01, 0x10))

_HEAD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
# Bytes from a zstd chunk record's opcode to its zstd frame: opcode, length, the head above,
# "zstd", the records' byte length.
_ZSTD_CHUNK_PREFIX = 1 + 8 + _CHUNK_HEAD.size + 4 + 8
MAX_CHUNK_BYTES = 1 << 30  # a chunk claiming more is damaged (the recorder writes about 1 s)

class RecordingError(UserError, ValueError):
    """A file that is not a readable run recording (the message names the file)."""


@dataclass(frozen=True)
class Damage:
    """A part of the file that failed a check and was skipped."""

    offset: int  # first byte skipped
    end: int  # first byte read again (resynchronised), or the file size
    what: str  # "chunk CRC mismatch", "record does not parse", ...
    start_ns: int | None = None  # message times the damaged chunk claims (None if not known)
    end_ns: int | None = None

    def describe(self) -> str:
        return f"bytes {self.offset}..{self.end}: {self.what}" if self.offset >= 0 else self.what


@dataclass(frozen=True)
class Gap:
    """Cycles missing from /feedback (damage in the middle of the file)."""

    first_cycle: int
    last_cycle: int
    t_from_s: float  # t_s of the last cycle before the gap
    t_to_s: float  # t_s of the first cycle after it

    @property
    def cycles(self) -> int:
        return self.last_cycle - self.first_cycle + 1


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
    damage: list[Damage] = field(default_factory=list)  # parts that failed a checksum or did not parse
    counts: dict[str, int] = field(default_factory=dict)  # messages per topic, also of topics not kept
    spill: SpillDir | None = None  # where spilled columns live (read_recording(..., spill=True))

    def close(self) -> None:
        """Remove the spilled columns' files (nothing to do for columns in memory)."""
        if self.spill is not None:
            self.spill.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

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
        n = len(next(iter(cols.values())))
        return [{k: cols[k][i] for k in keys} for i in range(n)]

    @property
    def plan_meta(self) -> dict[str, str]:
        return self.metadata_records.get("plan", {})

    @property
    def damaged(self) -> bool:
        return bool(self.damage)

    @property
    def intact(self) -> bool:
        """Finished (footer present) and every check passed."""
        return not self.truncated and not self.damage

    def count(self, topic: str) -> int:
        if topic in self.counts:
            return self.counts[topic]
        cols = self.topic(topic)
        return len(next(iter(cols.values()))) if cols else 0

    @property
    def label(self) -> str:
        return self.metadata.get("label") or self.metadata.get("planner") or self.path.stem

    @property
    def gaps(self) -> list[Gap]:
        """Runs of cycle numbers missing from /feedback (each with the t_s around it)."""
        fb = self.feedback
        cyc, t = fb.get("cycle"), fb.get("t_s")
        if cyc is None or t is None or len(cyc) < 2:
            return []
        out: list[Gap] = []
        prev = None  # (cycle, t_s) of the last finite cycle of the block before
        for cb, tb in pieces(cyc, t):
            ok = np.isfinite(cb)
            c, tt = cb[ok].astype(np.int64), tb[ok]
            if prev is not None and len(c):
                c, tt = np.concatenate([[prev[0]], c]), np.concatenate([[prev[1]], tt])
            jumps = np.flatnonzero(np.diff(c) > 1)
            out += [Gap(int(c[i] + 1), int(c[i + 1] - 1), float(tt[i]), float(tt[i + 1])) for i in jumps]
            if len(c):
                prev = (c[-1], tt[-1])
        return out

    def damage_line(self) -> str:
        """What failed its checks and what it cost ("" for an undamaged file)."""
        if not self.damage:
            return ""
        gaps = self.gaps
        lost = sum(g.cycles for g in gaps)
        spans = "; ".join(f"cycles {g.first_cycle}–{g.last_cycle} (t = {g.t_from_s:.3f}–{g.t_to_s:.3f} s)"
                          for g in gaps[:5]) + (f"; {len(gaps) - 5} more" if len(gaps) > 5 else "")
        parts = "; ".join(d.describe() for d in self.damage[:5]) + (
            f"; {len(self.damage) - 5} more" if len(self.damage) > 5 else "")
        cost = f"lost {lost} cycles: {spans}" if gaps else "no /feedback cycle lost"
        return (f"DAMAGED — {len(self.damage)} part(s) of the file failed their checksum or did not parse "
                f"({parts}); {cost}; read on from the next intact chunk")

    def status_line(self) -> str:
        """One line on completeness and integrity, for reports and the command line."""
        counts = ", ".join(f"{t} {self.count(t)}" for t in ("/plan", "/setpoint", "/feedback", "/timing", "/events"))
        damage = f"; {self.damage_line()}" if self.damage else ""
        if self.truncated:
            fb = self.feedback.get("t_s")
            span = nan_extrema(fb) if fb is not None and len(fb) else None
            until = f" up to t = {span[1]:.3f} s" if span else ""
            return (
                f"{self.path}: CUT OFF — the recording was not finished (crash or kill); "
                f"recovered {self.messages_read} messages{until} ({counts}); {self.cut_reason}{damage}"
            )
        if self.damage:
            return f"{self.path}: {self.damage_line()}; recovered {self.messages_read} messages ({counts})"
        return f"{self.path}: complete, {self.messages_read} messages ({counts})"


# -- columns ------------------------------------------------------------------------------------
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


def _flat_rows(rows: list) -> list[dict]:
    """Decoded messages -> flat dicts, in place where possible (the common shape: one level of
    nesting, e.g. `extra`)."""
    out = []
    for r in rows:
        if not isinstance(r, dict):
            continue
        r.pop("timestamp", None)
        nested = [k for k, v in r.items() if type(v) is dict]
        for k in nested:
            r.update(_flatten(r.pop(k), f"{k}."))
        out.append(r)
    return out


def _missing(dtype: np.dtype):
    return {"O": "", "b": False, "i": 0}.get(dtype.kind, np.nan)


class _Column:
    """One column in a buffer that grows by half again when full (one large allocation rather
    than a piece per chunk: thousands of small long-lived arrays would pin the heap between the
    chunks' short-lived buffers, and the process would keep memory it no longer uses)."""

    def __init__(self, dtype, capacity: int = 0):
        self.buf = np.full(capacity, _missing(np.dtype(dtype)), dtype=dtype)

    def _grow(self, size: int) -> None:
        new = np.full(size, _missing(self.buf.dtype), dtype=self.buf.dtype)
        new[: len(self.buf)] = self.buf
        self.buf = new

    def put(self, start: int, values: np.ndarray) -> None:
        kind, have = values.dtype.kind, self.buf.dtype.kind
        if kind != have:  # a column whose type changes between chunks: widen (bool -> float -> object)
            target = np.dtype(object) if "O" in (kind, have) else np.dtype(np.float64)
            if self.buf.dtype != target and have != "f":
                self.buf = self.buf.astype(target)
            values = values.astype(self.buf.dtype)
        end = start + len(values)
        if end > len(self.buf):
            self._grow(max(end, len(self.buf) + len(self.buf) // 2 + 1024))
        if self.buf.dtype == object:
            self.buf[start:end] = ["" if v is None else v for v in values]
        else:
            self.buf[start:end] = values

    def array(self, n: int) -> np.ndarray:
        if len(self.buf) < n:
            self._grow(n)
        out = self.buf[:n]
        return out.copy() if len(self.buf) > n else out  # let the spare capacity go


class _TopicColumns:
    """The columns of one topic, filled a chunk at a time."""

    def __init__(self, keep: frozenset[str] | None, expected: int = 0, spill: SpillDir | None = None):
        self.keep = keep
        self.spill = spill  # columns go to files here instead of memory
        self.expected = expected  # messages the summary says the topic has: the columns' size
        self.n = 0
        self.cols: dict[str, _Column] = {}

    def _want(self, name: str) -> bool:
        return self.keep is None or name in self.keep

    def _put(self, name: str, start: int, values: np.ndarray) -> None:
        col = self.cols.get(name)
        if col is None:
            if self.spill is not None:
                col = self.cols[name] = self.spill.column(name)
            else:
                col = self.cols[name] = _Column(values.dtype, self.expected if values.dtype.kind in "fi" else 0)
        col.put(start, values)

    def add(self, rows: list[dict], log_times: list[int]) -> None:
        """Rows of one chunk: flattened dicts, or with `keep` the decoded messages as they are
        (the kept fields are picked from them, `extra.x` from the nested object)."""
        if not rows:
            return
        n0 = self.n
        if self._want("log_time_ns"):
            self._put("log_time_ns", n0, np.asarray(log_times, dtype=np.int64))
        if self.keep is not None:
            for name in self.keep:
                if name == "log_time_ns":
                    continue
                head, _, rest = name.partition(".")
                if rest:
                    vals = [_pick(r.get(head), rest) for r in rows]
                else:
                    vals = [r.get(name) for r in rows]
                if any(v is not None for v in vals):  # a field this topic does not carry is no column
                    self._put(name, n0, _piece(vals))
            self.n += len(rows)
            return
        first = rows[0]
        names = dict.fromkeys(first)
        if any(len(r) != len(first) for r in rows):
            for r in rows:
                names.update(dict.fromkeys(r))
        for name in names:
            if not self._want(name):
                continue
            vals = [r.get(name) for r in rows]
            self._put(name, n0, _piece(vals))
        self.n += len(rows)

    def columns(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for name in list(self.cols):
            col = self.cols.pop(name)  # one column at a time: peak = columns + one
            out[name] = col.finish(self.n) if isinstance(col, SpillColumn) else col.array(self.n)
        return out


def _pick(value, path: str):
    """value[a][b]... for a dotted path, None where it is missing."""
    for key in path.split("."):
        if type(value) is not dict:
            return None
        value = value.get(key)
    return None if type(value) is dict else value


def _piece(vals: list) -> np.ndarray:
    """One column's values of one chunk -> array: strings as objects, booleans as bool, the rest
    as floats (None -> NaN)."""
    sample = next((v for v in vals if v is not None), None)
    if isinstance(sample, str):
        if all(isinstance(v, str) for v in vals if v is not None):
            return np.asarray(vals, dtype=object)
    elif isinstance(sample, bool):
        if all(isinstance(v, bool) for v in vals if v is not None):
            return np.asarray([bool(v) for v in vals], dtype=bool)
    try:
        return np.asarray(vals, dtype=np.float64)
    except (TypeError, ValueError):
        return np.asarray([v if isinstance(v, (int, float)) and not isinstance(v, bool) else np.nan for v in vals],
                          dtype=np.float64)


# -- the record walk --------------------------------------------------------------------------------
class _Walk:
    """Reads records from a file, checks them and resynchronises after damage."""

    def __init__(self, f, size: int, path: Path):
        self.f = f
        self.size = size
        self.path = path
        self.damage: list[Damage] = []
        self.crc = zlib.crc32(MAGIC)  # of every byte before the current record, while contiguous
        self.crc_valid = True  # false once a span was skipped: the data-section CRC then cannot match
        self.complete = False
        self.cut_reason = ""
        self.summary_start: int | None = None
        self.summary_crc = 0
        self.summary_bytes_crc = 0

    def read_at(self, pos: int, n: int) -> bytes:
        self.f.seek(pos)
        return self.f.read(n)

    def find_next_chunk(self, pos: int) -> int | None:
        """Offset of the next chunk record after `pos` whose CRC checks, or None."""
        window = 1 << 20
        start = pos + 1
        while start < self.size:
            buf = self.read_at(start, window + 4)
            i = buf.find(ZSTD_FRAME)
            while i >= 0:
                cand = start + i - _ZSTD_CHUNK_PREFIX
                if cand > pos and self._chunk_ok(cand):
                    return cand
                i = buf.find(ZSTD_FRAME, i + 1)
            start += window
        return None

    def _chunk_ok(self, pos: int) -> bool:
        head = self.read_at(pos, 9)
        if len(head) < 9:
            return False
        opcode, length = _HEAD.unpack(head)
        if opcode != OP_CHUNK or length > MAX_CHUNK_BYTES or pos + 9 + length > self.size:
            return False
        try:
            return self.decode_chunk(self.read_at(pos + 9, length))[1] == ""
        except Exception:  # noqa: BLE001 - a candidate that does not parse is not a chunk
            return False

    @staticmethod
    def decode_chunk(body: bytes) -> tuple[tuple[int, int], str, bytes]:
        """((start_ns, end_ns), problem or "", decompressed records)."""
        start_ns, end_ns, size, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
        pos = _CHUNK_HEAD.size
        compression = body[pos : pos + clen].decode("ascii", "replace")
        pos += clen
        (n,) = struct.unpack_from("<Q", body, pos)
        data = body[pos + 8 : pos + 8 + n]
        if len(data) != n:
            return (start_ns, end_ns), "chunk shorter than its header says", b""
        if size > MAX_CHUNK_BYTES:
            return (start_ns, end_ns), f"chunk claims {size} bytes uncompressed", b""
        if compression == "zstd":
            try:
                raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
            except zstandard.ZstdError as exc:
                return (start_ns, end_ns), f"chunk does not decompress ({exc})", b""
        elif compression == "":
            raw = data
        else:
            return (start_ns, end_ns), f"unknown chunk compression {compression!r}", b""
        if crc and zlib.crc32(raw) != crc:
            return (start_ns, end_ns), "chunk CRC mismatch", b""
        if len(raw) != size:
            return (start_ns, end_ns), "chunk size differs from its header", b""
        return (start_ns, end_ns), "", raw

    def records(self):
        """Yield (opcode, body, extra) of every intact record in the data section; chunks are
        checked and yielded as ("chunk", raw records). Damage is noted and skipped."""
        pos = len(MAGIC)
        while True:
            if pos + 9 > self.size:
                if pos < self.size or not self.complete:
                    self.cut_reason = self.cut_reason or "the file ends without a footer"
                return
            head = self.read_at(pos, 9)
            opcode, length = _HEAD.unpack(head)
            end = pos + 9 + length
            if opcode not in KNOWN_OPCODES or end > self.size or (opcode == OP_CHUNK and length > MAX_CHUNK_BYTES):
                resume = self.find_next_chunk(pos)
                if resume is None:
                    if opcode in KNOWN_OPCODES and end > self.size:
                        self.cut_reason = "reading stopped at a cut record (the file ends inside it)"
                    else:
                        self._damaged(pos, self.size, f"record with opcode 0x{opcode:02x} and length {length} "
                                      "does not fit; no intact chunk after it")
                        self.cut_reason = "the file ends after damage without an intact chunk"
                    return
                self._damaged(pos, resume, f"record with opcode 0x{opcode:02x} and length {length} does not fit")
                pos = resume
                continue
            body = self.read_at(pos + 9, length)
            if self.crc_valid:
                if opcode == OP_DATA_END:
                    (data_crc,) = struct.unpack_from("<I", body, 0) if len(body) >= 4 else (0,)
                    if data_crc and data_crc != self.crc:
                        self._damaged(len(MAGIC), pos, "data-section CRC mismatch (some record in the data "
                                      "section was altered)")
                else:
                    self.crc = zlib.crc32(body, zlib.crc32(head, self.crc))
            if opcode == OP_DATA_END:
                self.summary_start = end
                pos = end
                continue
            if opcode == OP_FOOTER:
                self._check_footer(pos, head, body)
                self.complete = True
                return
            if self.summary_start is not None:
                self.summary_bytes_crc = zlib.crc32(body, zlib.crc32(head, self.summary_bytes_crc))
                pos = end
                continue  # summary records repeat what the data section holds
            if opcode == OP_CHUNK:
                try:
                    (start_ns, end_ns), problem, raw = self.decode_chunk(body)
                except (struct.error, IndexError) as exc:
                    (start_ns, end_ns), problem, raw = (None, None), f"chunk header does not parse ({exc})", b""
                if problem:
                    nxt = self.read_at(end, 9)
                    if len(nxt) == 9 and _HEAD.unpack(nxt)[0] in KNOWN_OPCODES and end + 9 + _HEAD.unpack(nxt)[1] <= self.size:
                        self._damaged(pos, end, problem, start_ns, end_ns)
                    else:  # its length is damaged too: find the next chunk from here
                        resume = self.find_next_chunk(pos)
                        self._damaged(pos, resume if resume is not None else self.size, problem, start_ns, end_ns)
                        if resume is None:
                            self.cut_reason = "the file ends after damage without an intact chunk"
                            return
                        pos = resume
                        continue
                else:
                    yield OP_CHUNK, raw
            elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_METADATA, OP_ATTACHMENT, OP_MESSAGE):
                yield opcode, body
            pos = end

    def _check_footer(self, pos: int, head: bytes, body: bytes) -> None:
        if len(body) < 20:
            return
        summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", body, 0)
        if not summary_crc or not summary_start:
            return
        # The summary CRC covers the summary through the footer's summary_offset_start field.
        crc = zlib.crc32(head + body[:16], self.summary_bytes_crc)
        if crc != summary_crc:
            self._damaged(summary_start, pos, "summary CRC mismatch (the index at the end of the file was "
                          "altered; the data section is read without it)")

    def _damaged(self, offset: int, end: int, what: str, start_ns=None, end_ns=None) -> None:
        self.crc_valid = False
        d = Damage(offset, end, what, start_ns, end_ns)
        self.damage.append(d)
        log.warning("%s: %s", self.path, d.describe())


def _messages(raw: bytes):
    """(channel_id, log_time, data) of the message records in a chunk's records; other records
    (a writer may put channels into chunks) as (opcode, body)."""
    pos, end = 0, len(raw)
    while pos + 9 <= end:
        opcode, length = _HEAD.unpack_from(raw, pos)
        body_end = pos + 9 + length
        if body_end > end:
            raise ValueError("record runs past the chunk")
        if opcode == OP_MESSAGE:
            channel_id, _seq, log_time, _pub = _MESSAGE.unpack_from(raw, pos + 9)
            yield channel_id, log_time, raw[pos + 9 + 22 : body_end]
        else:
            yield -opcode, 0, raw[pos + 9 : body_end]
        pos = body_end


def read_recording(path: str | Path, fields: Mapping[str, Iterable[str]] | None = None,
                   spill: bool | str | Path = False) -> Recording:
    """Read a recording, complete, cut off or damaged. `fields` ({topic: column names}) keeps
    only those columns and topics (`/events` is always read whole). `spill` (True, or a folder for the temporary files) keeps the columns
    (but /events) on disk as float64 `SpillColumn`s read back in blocks: memory then does not
    grow with the run's length; close the recording (or use it as a context manager) to remove
    the files. Raises RecordingError for a file that is not an MCAP recording at all (missing,
    empty, wrong magic)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(len(MAGIC))
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read recording: {exc}") from None
    if head != MAGIC:
        what = "empty file" if not head else "not an MCAP file"
        raise RecordingError(f"{path}: {what} (no MCAP magic); nothing was recorded or this is another file")

    keep = None if fields is None else {t: frozenset(v) for t, v in fields.items()}
    spill_dir = SpillDir(None if spill is True else spill) if spill else None
    try:
        return _read(path, keep, spill_dir)
    except BaseException:
        if spill_dir is not None:  # a failed read leaves no files behind
            spill_dir.close()
        raise


def _read(path: Path, keep: dict[str, frozenset[str]] | None, spill_dir: SpillDir | None) -> Recording:
    """The body of `read_recording`: the walk over the file, a chunk at a time."""
    channels: dict[int, str] = {}
    skipped: dict[int, str] = {}  # channels of topics not kept: counted, not decoded
    counts: dict[str, int] = {}
    builders: dict[str, _TopicColumns] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    n = 0

    def channel(body: bytes) -> None:
        c = Channel.read(ReadDataStream(_Bytes(body)))
        counts.setdefault(c.topic, 0)
        if keep is not None and c.topic not in keep and c.topic != "/events":
            skipped[c.id] = c.topic
        else:
            channels[c.id] = c.topic
            builders.setdefault(c.topic, _TopicColumns(None if keep is None or c.topic == "/events"
                                                       else keep[c.topic],
                                                       expected.get(c.id, 0),
                                                       None if c.topic == "/events" else spill_dir))

    def decode(batch: dict[int, tuple[list[bytes], list[int]]]) -> None:
        nonlocal n
        for cid, (bodies, times) in batch.items():
            try:
                rows = orjson.loads(b"[" + b",".join(bodies) + b"]")
            except orjson.JSONDecodeError:
                rows, kept = [], []
                for b, t in zip(bodies, times):
                    try:
                        rows.append(orjson.loads(b))
                        kept.append(t)
                    except orjson.JSONDecodeError:
                        log.warning("%s: skipped a %s message that is not JSON", path, channels[cid])
                times = kept
            builder = builders[channels[cid]]
            if builder.keep is not None:  # a projection: fields are picked, nothing is flattened
                flat = [r for r in rows if isinstance(r, dict)]
            else:
                flat = _flat_rows(rows)
            if len(flat) != len(rows):  # a message that is not a JSON object: dropped with its time
                times = [t for r, t in zip(rows, times) if isinstance(r, dict)]
                log.warning("%s: skipped %d %s messages that are not JSON objects", path, len(rows) - len(flat),
                            channels[cid])
            builder.add(flat, times)
            counts[channels[cid]] += len(flat)
            n += len(flat)

    def add_raw_records(opcode: int, body: bytes, batch) -> None:
        nonlocal n
        try:
            if opcode == OP_CHANNEL:
                channel(body)
            elif opcode == OP_METADATA:
                m = Metadata.read(ReadDataStream(_Bytes(body)))
                metadata[m.name] = dict(m.metadata)
            elif opcode == OP_ATTACHMENT:
                a = Attachment.read(ReadDataStream(_Bytes(body)))
                attachments[a.name] = bytes(a.data)
            elif opcode == OP_MESSAGE:
                channel_id, _seq, log_time, _pub = _MESSAGE.unpack_from(body, 0)
                if channel_id in channels:
                    b, t = batch.setdefault(channel_id, ([], []))
                    b.append(body[22:])
                    t.append(log_time)
                elif channel_id in skipped:
                    counts[skipped[channel_id]] += 1
                    n += 1
        except Exception as exc:  # noqa: BLE001 - a damaged record is reported, not fatal
            walk._damaged(-1, -1, f"a record with opcode 0x{opcode:02x} does not parse ({type(exc).__name__})")

    with path.open("rb") as f:
        size = path.stat().st_size
        expected = _summary_counts(f, size)
        walk = _Walk(f, size, path)
        loose: dict[int, tuple[list[bytes], list[int]]] = {}  # messages outside chunks
        for opcode, body in walk.records():
            if opcode == OP_CHUNK:
                batch: dict[int, tuple[list[bytes], list[int]]] = {}
                try:
                    for cid, log_time, data in _messages(body):
                        if cid < 0:
                            add_raw_records(-cid, data, batch)
                        elif cid in channels:
                            b, t = batch.setdefault(cid, ([], []))
                            b.append(data)
                            t.append(log_time)
                        elif cid in skipped:
                            counts[skipped[cid]] += 1
                            n += 1
                except (ValueError, struct.error) as exc:
                    walk._damaged(-1, -1, f"a chunk's records do not parse ({exc})")
                    continue
                decode(batch)
            else:
                add_raw_records(opcode, body, loose)
                if sum(len(b) for b, _ in loose.values()) >= 1000:
                    decode(loose)
                    loose = {}
        decode(loose)
    topics = {t: b.columns() for t, b in builders.items() if b.n}
    complete = walk.complete
    rec = Recording(
        path=path,
        metadata=metadata.get("run", {}),
        attachments=attachments,
        topics=topics,
        truncated=not complete,
        messages_read=n,
        metadata_records=metadata,
        cut_reason="" if complete else walk.cut_reason or "the file ends without a footer",
        damage=walk.damage,
        counts=counts,
        spill=spill_dir,
    )
    if not rec.intact:
        log.info("%s", rec.status_line())
    return rec


def _summary_counts(f, size: int) -> dict[int, int]:
    """Messages per channel from the summary's Statistics record of a finished file, so the
    columns are allocated once at their size ({} when there is no usable summary; a count the
    file cannot hold is ignored, as a damaged summary may claim anything)."""
    try:
        f.seek(size - len(MAGIC) - 29)
        tail = f.read(29 + len(MAGIC))
        if len(tail) != 29 + len(MAGIC) or tail[-len(MAGIC):] != MAGIC or tail[0] != OP_FOOTER:
            return {}
        summary_start, summary_offset_start, _crc = struct.unpack_from("<QQI", tail, 9)
        end = summary_offset_start or (size - len(MAGIC) - 29)
        if not 0 < summary_start < end <= size:
            return {}
        f.seek(summary_start)
        blob = f.read(min(end - summary_start, 1 << 24))
        pos = 0
        while pos + 9 <= len(blob):
            opcode, length = _HEAD.unpack_from(blob, pos)
            if opcode == 0x0B:  # Statistics
                stats = Statistics.read(ReadDataStream(_Bytes(blob[pos + 9 : pos + 9 + length])))
                limit = size // 20  # no message record is shorter than 31 bytes
                return {c: n for c, n in stats.channel_message_counts.items() if 0 <= n <= limit}
            pos += 9 + length
    except Exception:  # noqa: BLE001 - a hint only: without it the columns grow as they fill
        return {}
    return {}


class _Bytes:
    """The minimal file interface ReadDataStream needs, over bytes."""

    def __init__(self, data: bytes):
        self._data = memoryview(data)
        self._pos = 0

    def read(self, n: int = -1) -> bytes:
        end = len(self._data) if n < 0 else self._pos + n
        out = bytes(self._data[self._pos : end])
        self._pos += len(out)
        return out
