"""A chunked MCAP writer with a cheap per-message path, written from the MCAP specification
(https://mcap.dev/spec). Records other than messages and message indexes are encoded by the
`mcap` package's record classes; only the two records that occur once per message are packed
here, because in the `mcap` writer they cost about 4 µs a message and, for the message indexes
written at each flush, about 1.3 ms per 1000 messages, which a 1 ms cycle cannot absorb.

Layout written: magic, Header, then in the data section Schema and Channel records as they are
registered, Metadata and Attachment records as they come, and per flush one zstd Chunk followed
by its Message Index records (sorted by log time). `finish()` writes Data End, the summary
(schemas, channels, statistics, chunk/attachment/metadata indexes), the summary offsets, the
Footer with the summary CRC, and the closing magic. Until then a reader that streams records
can read everything up to the last flush.
"""

from __future__ import annotations

import struct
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
    """One writer, one thread (no locking). Offsets are counted here, so `stream` need not be
    seekable; it is flushed to the OS by `flush()`."""

    def __init__(self, stream: BinaryIO, profile: str = "", library: str = "", zstd_level: int = 3):
        self._out = stream
        self._pos = 0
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
    def _write(self, data: bytes) -> int:
        offset = self._pos
        self._out.write(data)
        self._pos += len(data)
        return offset

    @staticmethod
    def _encode(record: McapRecord) -> bytes:
        rb = RecordBuilder()
        record.write(rb)
        return rb.end()

    def _record(self, record: McapRecord) -> tuple[int, int]:
        data = self._encode(record)
        return self._write(data), len(data)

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
        offset, length = self._record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        offset, length = self._record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                                 media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(offset=offset, length=length, log_time=log_time,
                                                        create_time=create_time, data_size=len(data), name=name,
                                                        media_type=media_type))

    @property
    def open_chunk_messages(self) -> int:
        return sum(len(v) for v in self._index.values()) // 2

    def _finalize_chunk(self) -> None:
        if not self._index:
            return
        raw = bytes(self._chunk)
        compressed = self._zstd.compress(raw)
        start, end = int(self._chunk_start), int(self._chunk_end)
        chunk_offset, chunk_length = self._record(Chunk(compression="zstd", data=compressed, message_start_time=start,
                                                        message_end_time=end, uncompressed_crc=zlib.crc32(raw),
                                                        uncompressed_size=len(raw)))
        index_offsets: dict[int, int] = {}
        parts = []
        pos = self._pos
        n_messages = 0
        for channel_id, flat in self._index.items():
            entries = np.asarray(flat, dtype="<u8").reshape(-1, 2)
            # Index entries sorted by log time, as readers that merge channels expect.
            entries = entries[np.argsort(entries[:, 0], kind="stable")]
            body = entries.tobytes()
            head = _MESSAGE_INDEX.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id, len(body))
            index_offsets[channel_id] = pos
            pos += len(head) + len(body)
            parts += (head, body)
            self._channel_counts[channel_id] = self._channel_counts.get(channel_id, 0) + len(entries)
            n_messages += len(entries)
        block = b"".join(parts)
        self._write(block)
        self._chunk_indexes.append(ChunkIndex(message_start_time=start, message_end_time=end,
                                              chunk_start_offset=chunk_offset, chunk_length=chunk_length,
                                              message_index_offsets=index_offsets, message_index_length=len(block),
                                              compression="zstd", compressed_size=len(compressed),
                                              uncompressed_size=len(raw)))
        self._message_count += n_messages
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self._reset_chunk()

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and hand everything to the OS."""
        self._finalize_chunk()
        self._out.flush()

    def finish(self) -> None:
        """Write the summary and footer: the file is complete. Does not close the stream."""
        self._finalize_chunk()
        self._record(DataEnd(data_section_crc=0))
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
