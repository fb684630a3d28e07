"""Reading what an MCAP file holds record by record, closed or not: :func:`scan_mcap`
finds the complete, valid records and what was lost (docs/bags.md, "Recovery").
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk

from rwbike_bag.errors import BagError
from rwbike_bag.metadata import MCAP_MAGIC


class BagRecoveryError(BagError):
    """A bag that cannot be recovered as asked; the message names the file and why."""


_RECORD_HEADER = 9          # opcode (1 byte) + length (8 bytes)
_CHUNK_TIMES = 16           # message_start_time, message_end_time at the start of a chunk
# Exceptions the mcap record parsers raise on malformed bytes.
_PARSE_ERRORS = (McapError, struct.error, UnicodeDecodeError, ValueError, EOFError,
                 KeyError, IndexError, MemoryError, OverflowError)



# --- what was found and lost --------------------------------------------------------------------

@dataclass(frozen=True)
class LostPart:
    """A part of an MCAP file that could not be kept.

    Attributes
    ----------
    offset : int
        Byte offset of the record in the damaged file.
    size : int
        Bytes of it present in the file.
    record : str
        The record type ('CHUNK', 'MESSAGE_INDEX', …, from its opcode).
    reason : str
        'truncated' (the file ends inside it) or 'corrupt' (CRC or parse failure).
    detail : str
        A sentence for the user.
    start_ns, end_ns : int or None
        Log-time range of the messages in a lost chunk, when its header was readable.
    """

    offset: int
    size: int
    record: str
    reason: str
    detail: str
    start_ns: int | None = None
    end_ns: int | None = None

    def as_dict(self) -> dict:
        """Plain data for JSON output."""
        return {'offset': self.offset, 'size_bytes': self.size, 'record': self.record,
                'reason': self.reason, 'detail': self.detail, 'start_ns': self.start_ns,
                'end_ns': self.end_ns}


@dataclass
class McapScan:
    """The readable contents of one MCAP file, in file order."""

    path: Path
    size: int
    header: Header | None = None
    schemas: dict = field(default_factory=dict)       # id -> Schema
    channels: dict = field(default_factory=dict)      # id -> Channel
    groups: list = field(default_factory=list)        # lists of Message: one per chunk
    metadata: list = field(default_factory=list)      # Metadata records
    attachments: list = field(default_factory=list)   # Attachment records
    compression: str | None = None
    chunks: int = 0
    complete: bool = False                            # footer and closing magic present
    lost: list = field(default_factory=list)          # LostPart
    orphans: int = 0                                  # messages of an unknown channel

    @property
    def intact(self) -> bool:
        """Closed (summary and footer) and nothing lost."""
        return self.complete and not self.lost

    def topic_counts(self) -> dict[str, int]:
        """Messages kept, by topic (every channel's topic, 0 without messages)."""
        counts = {c.topic: 0 for c in self.channels.values()}
        for group in self.groups:
            for m in group:
                topic = self.channels[m.channel_id].topic
                counts[topic] += 1
        return counts

    def message_times(self) -> tuple[int, int] | None:
        """First and last log time of the kept messages (ns); None without messages."""
        times = [m.log_time for g in self.groups for m in g]
        return (min(times), max(times)) if times else None


def record_name(opcode: int) -> str:
    """The MCAP record type of ``opcode`` ('CHUNK', ...), or its hex value if unknown."""
    try:
        return Opcode(opcode).name
    except ValueError:
        return f'opcode 0x{opcode:02x}'


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def scan_mcap(path) -> McapScan:
    """Read every complete, valid record of an MCAP file (with or without a summary).

    Raises
    ------
    BagRecoveryError
        If the file is empty or not an MCAP file.
    """
    path = Path(path)
    data = path.read_bytes()
    if not data:
        raise BagRecoveryError(f'{path} is empty (0 bytes): there is nothing to recover')
    if not data.startswith(MCAP_MAGIC):
        raise BagRecoveryError(f'{path} is not an MCAP file: it starts with {data[:8]!r}, '
                               f'an MCAP file starts with {MCAP_MAGIC!r}')
    scan = McapScan(path=path, size=len(data))
    loose: list[Message] = []   # messages outside chunks, grouped as they come
    pos = len(MCAP_MAGIC)
    while pos < len(data):
        opcode = data[pos]
        if len(data) - pos < _RECORD_HEADER:
            scan.lost.append(_truncated(data, pos, opcode, record_name(opcode)))
            break
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        end = pos + _RECORD_HEADER + length
        name = record_name(opcode)
        if end > len(data):
            scan.lost.append(_truncated(data, pos, opcode, name))
            break
        body = data[pos + _RECORD_HEADER:end]
        if opcode == Opcode.FOOTER:
            scan.complete = data[end:] == MCAP_MAGIC
            if not scan.complete:
                scan.lost.append(LostPart(end, len(data) - end, 'FOOTER', 'corrupt',
                                          'the footer is not followed by the closing magic'))
            break
        try:
            _take(scan, opcode, body, pos, loose)
        except _PARSE_ERRORS as exc:
            scan.lost.append(LostPart(pos, end - pos, name, 'corrupt',
                                      f'{name} record at byte {pos} cannot be parsed: {exc}'))
        pos = end
    if loose:
        scan.groups.append(loose)
    # Messages must refer to a known channel; others cannot be written back.
    for i, group in enumerate(scan.groups):
        kept = [m for m in group if m.channel_id in scan.channels]
        scan.orphans += len(group) - len(kept)
        scan.groups[i] = kept
    scan.groups = [g for g in scan.groups if g]
    return scan


def _truncated(data: bytes, pos: int, opcode: int, name: str) -> LostPart:
    present = len(data) - pos
    if opcode == Opcode.CHUNK and present >= _RECORD_HEADER + _CHUNK_TIMES:
        start, stop = struct.unpack_from('<QQ', data, pos + _RECORD_HEADER)
        return LostPart(pos, present, name, 'truncated',
                        f'the last chunk is cut off ({present} bytes present): its messages '
                        f'(log times {start} to {stop} ns) are dropped', start, stop)
    if opcode == Opcode.CHUNK:
        return LostPart(pos, present, name, 'truncated',
                        f'the last chunk is cut off ({present} bytes present): dropped')
    if opcode in (Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.STATISTICS,
                  Opcode.SUMMARY_OFFSET, Opcode.METADATA_INDEX, Opcode.ATTACHMENT_INDEX,
                  Opcode.DATA_END):
        return LostPart(pos, present, name, 'truncated',
                        f'the file ends inside an index record ({name}); no data is lost, '
                        f'the index is rebuilt')
    return LostPart(pos, present, name, 'truncated',
                    f'the file ends inside a {name} record ({present} bytes present): dropped')


def _take(scan: McapScan, opcode: int, body: bytes, pos: int, loose: list) -> None:
    """Parse one complete record and add what it holds to ``scan``."""
    if opcode == Opcode.HEADER:
        scan.header = Header.read(_stream(body))
    elif opcode == Opcode.SCHEMA:
        schema = Schema.read(_stream(body))
        scan.schemas.setdefault(schema.id, schema)
    elif opcode == Opcode.CHANNEL:
        channel = Channel.read(_stream(body))
        scan.channels.setdefault(channel.id, channel)
    elif opcode == Opcode.MESSAGE:
        loose.append(Message.read(_stream(body), len(body)))
    elif opcode == Opcode.CHUNK:
        chunk = Chunk.read(_stream(body))
        # Layout: start, end, uncompressed size (8 bytes each), CRC (4), compression
        # (length-prefixed string), data length (8), data.
        (name_length,) = struct.unpack_from('<I', body, 28)
        (data_length,) = struct.unpack_from('<Q', body, 32 + name_length)
        if len(chunk.data) != data_length:
            raise ValueError(f'chunk holds {len(chunk.data)} data bytes, its length field '
                             f'says {data_length}')
        try:
            records = breakup_chunk(chunk, validate_crc=True)
        except _PARSE_ERRORS as exc:
            scan.lost.append(LostPart(
                pos, _RECORD_HEADER + len(body), 'CHUNK', 'corrupt',
                f'the chunk at byte {pos} is corrupt ({exc}): its messages (log times '
                f'{chunk.message_start_time} to {chunk.message_end_time} ns) are dropped',
                chunk.message_start_time, chunk.message_end_time))
            return
        if scan.compression is None:
            scan.compression = chunk.compression
        scan.chunks += 1
        messages = []
        for record in records:
            if isinstance(record, Schema):
                scan.schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                scan.channels.setdefault(record.id, record)
            elif isinstance(record, Message):
                messages.append(record)
        if loose:
            scan.groups.append(list(loose))
            loose.clear()
        if messages:
            scan.groups.append(messages)
    elif opcode == Opcode.METADATA:
        scan.metadata.append(Metadata.read(_stream(body)))
    elif opcode == Opcode.ATTACHMENT:
        scan.attachments.append(Attachment.read(_stream(body)))
    # Indexes, statistics, data end and summary offsets are rebuilt by the writer.
