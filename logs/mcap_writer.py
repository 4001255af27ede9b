"""A chunked MCAP writer with a cheap per-message path, written from the MCAP specification
(https://mcap.dev/spec). Records other than messages and message indexes are encoded by the
`mcap` package's record classes; only the two records that occur once per message are packed
here, because in the `mcap` writer they cost about 4 µs a message and, for the message indexes
written at each flush, about 1.3 ms per 1000 messages, which a 1 ms cycle cannot absorb.

Layout written: magic, Header, then in the data section Schema and Channel records as they are
registered, Metadata and Attachment records as they come, and per flush one zstd Chunk followed
by its Message Index records (sorted by log time). `finish()` writes Data End (with the CRC of every byte before it), the summary
(schemas, channels, statistics, chunk/attachment/metadata indexes), the summary offsets, the
Footer with the summary CRC, and the closing magic. Until then a reader that streams records
can read everything up to the last flush.
"""

from __future__ import annotations

import queue
import struct
import threading
import zlib
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
# Message record: opcode, record length, channel id, sequence, log time, publish time, then data.
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 2 + 4 + 8 + 8
# Message Index record head: opcode, record length, channel id, byte length of the entries.
_MESSAGE_INDEX = struct.Struct("<BQHI")


class McapWriter:
    """Called from one thread. Offsets are counted here, so `stream` need not be seekable.

    With `background` (the default) `flush()` hands the closed chunk to a worker thread that
    compresses it (zstd releases the GIL) and writes it with its indexes, so the caller's cycle
    is not stalled for the compression; `messages_on_disk` counts what the worker has written
    and flushed to the OS. `finish()` waits for the worker. Without `background` a flush
    compresses and writes in the caller's thread."""

    def __init__(self, stream: BinaryIO, profile: str = "", library: str = "", zstd_level: int = 3,
                 background: bool = True):
        self._out = stream
        self._pos = 0
        self._crc = 0  # CRC-32 of every byte written so far: the data-section CRC in Data End
        self._lock = threading.Lock()  # the stream and the offsets, shared with the worker
        self._background = background
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._worker: threading.Thread | None = None
        self._worker_error: BaseException | None = None
        self.messages_on_disk = 0
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._reset_chunk()
        self._write(MAGIC)
        self._record(Header(profile=profile, library=library))

    # -- low level -------------------------------------------------------------------------
    def _write(self, data: bytes, flush: bool = False) -> int:
        with self._lock:
            offset = self._pos
            self._out.write(data)
            self._pos += len(data)
            self._crc = zlib.crc32(data, self._crc)
            if flush:
                self._out.flush()
            return offset

    @staticmethod
    def _encode(record: McapRecord) -> bytes:
        rb = RecordBuilder()
        record.write(rb)
        return rb.end()

    def _record(self, record: McapRecord, flush: bool = False) -> tuple[int, int]:
        data = self._encode(record)
        return self._write(data, flush), len(data)

    def _reset_chunk(self) -> None:
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel -> [log_time, offset, log_time, offset, ...]
        self._chunk_start: int | None = None
        self._chunk_end = 0

    # -- data ------------------------------------------------------------------------------
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel = Channel(id=len(self._channels), topic=topic, message_encoding=message_encoding, metadata={},
                          schema_id=schema_id)
        self._channels.append(channel)
        self._record(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, sequence: int = 0) -> None:
        """Append one message to the open chunk (log time = publish time)."""
        chunk = self._chunk
        offset = len(chunk)
        chunk += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, log_time)
        chunk += data
        entries = self._index.get(channel_id)
        if entries is None:
            entries = self._index[channel_id] = []
        entries.append(log_time)
        entries.append(offset)
        if self._chunk_start is None or log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        # Metadata and attachments are rare and precious: on disk at once.
        offset, length = self._record(Metadata(name=name, metadata=dict(data)), flush=True)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        offset, length = self._record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                                 media_type=media_type, data=data), flush=True)
        self._attachment_indexes.append(AttachmentIndex(offset=offset, length=length, log_time=log_time,
                                                        create_time=create_time, data_size=len(data), name=name,
                                                        media_type=media_type))

    def _take_chunk(self):
        """The open chunk as a job for `_write_chunk`, and a fresh one opened (None if empty)."""
        if not self._index:
            return None
        # The buffer itself, not a copy: _reset_chunk gives add_message a new one.
        job = (self._chunk, self._index, int(self._chunk_start), int(self._chunk_end))
        self._reset_chunk()
        return job

    def _write_chunk(self, job) -> None:
        raw, index, start, end = job
        compressed = self._zstd.compress(raw)
        chunk_bytes = self._encode(Chunk(compression="zstd", data=compressed, message_start_time=start,
                                         message_end_time=end, uncompressed_crc=zlib.crc32(raw),
                                         uncompressed_size=len(raw)))
        parts = []
        relative: dict[int, int] = {}
        rel = len(chunk_bytes)
        counts = {}
        for channel_id, flat in index.items():
            entries = np.asarray(flat, dtype="<u8").reshape(-1, 2)
            # Index entries sorted by log time, as readers that merge channels expect.
            entries = entries[np.argsort(entries[:, 0], kind="stable")]
            body = entries.tobytes()
            head = _MESSAGE_INDEX.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id, len(body))
            relative[channel_id] = rel
            rel += len(head) + len(body)
            parts += (head, body)
            counts[channel_id] = len(entries)
        block = b"".join(parts)
        with self._lock:
            # The chunk and its message indexes are contiguous, as the spec requires.
            chunk_offset = self._pos
            self._out.write(chunk_bytes)
            self._out.write(block)
            self._pos += len(chunk_bytes) + len(block)
            self._crc = zlib.crc32(block, zlib.crc32(chunk_bytes, self._crc))
            self._out.flush()
            self._chunk_indexes.append(ChunkIndex(
                message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
                chunk_length=len(chunk_bytes),
                message_index_offsets={c: chunk_offset + r for c, r in relative.items()},
                message_index_length=len(block), compression="zstd", compressed_size=len(compressed),
                uncompressed_size=len(raw)))
            for c, n in counts.items():
                self._channel_counts[c] = self._channel_counts.get(c, 0) + n
            n_messages = sum(counts.values())
            self._message_count += n_messages
            self._start_time = start if self._start_time is None else min(self._start_time, start)
            self._end_time = max(self._end_time, end)
            self.messages_on_disk += n_messages

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                self._write_chunk(job)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
                self._worker_error = exc
                return

    def _check_worker(self) -> None:
        # Sticky: once the worker has failed (a full disk) it is gone, and every later call says
        # so, instead of queueing chunks nobody writes.
        if self._worker_error is not None:
            raise self._worker_error

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and write it, in the background or here."""
        self._check_worker()
        job = self._take_chunk()
        if job is not None and self._background:
            if self._worker is None:
                self._worker = threading.Thread(target=self._work, name="mcap-writer", daemon=True)
                self._worker.start()
            self._jobs.put(job)
        elif job is not None:
            self._write_chunk(job)
        with self._lock:
            self._out.flush()

    def _drain(self) -> None:
        if self._worker is not None:
            self._jobs.put(None)
            self._worker.join()
            self._worker = None
        self._check_worker()

    def finish(self) -> None:
        """Write the remaining chunk, the summary and footer: the file is complete. Does not
        close the stream."""
        job = self._take_chunk()
        self._drain()
        if job is not None:
            self._write_chunk(job)
        self._record(DataEnd(data_section_crc=self._crc))
        summary_start = self._pos
        groups: list[tuple[int, list[McapRecord]]] = [
            (Opcode.SCHEMA, list(self._schemas)),
            (Opcode.CHANNEL, list(self._channels)),
            (Opcode.STATISTICS, [Statistics(
                message_count=self._message_count, schema_count=len(self._schemas),
                channel_count=len(self._channels), attachment_count=len(self._attachment_indexes),
                metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
                message_start_time=self._start_time or 0, message_end_time=self._end_time,
                channel_message_counts=dict(self._channel_counts))]),
            (Opcode.CHUNK_INDEX, list(self._chunk_indexes)),
            (Opcode.ATTACHMENT_INDEX, list(self._attachment_indexes)),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]
        summary = bytearray()
        offsets = []
        for opcode, records in groups:
            if not records:
                continue
            begin = len(summary)
            for r in records:
                summary += self._encode(r)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=len(summary) - begin))
        summary_offset_start = summary_start + len(summary)
        for o in offsets:
            summary += self._encode(o)
        # The summary CRC covers the summary through the footer's summary_offset_start field.
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(bytes(summary)))
        self._write(bytes(summary))
        self._record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc))
        self._write(MAGIC)
        self._out.flush()
