"""The records of an MCAP file, read without trusting it: a truncated or corrupt file raises
:class:`McapError` naming the file and the byte offset where it broke, or, salvaging, keeps
the complete chunks before that point."""

from __future__ import annotations

import logging
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import mcap.exceptions
import zstandard
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from .writer import MCAP_SUFFIX, PART_SUFFIX

log = logging.getLogger(__name__)


class McapError(mcap.exceptions.McapError):
    """An MCAP file that cannot be read as episodes; names the file and where it broke."""

    def __init__(self, path: str | os.PathLike, problem: str, offset: int | None = None) -> None:
        self.path = str(path)
        self.offset = offset
        self.problem = problem
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"{self.path}{where}: {problem}")


@dataclass
class RawFile:
    """What a file holds, by record kind (messages in file order)."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def _describe_break(path: Path, offset: int, cause: BaseException) -> str:
    size = path.stat().st_size
    if isinstance(cause, mcap.exceptions.InvalidMagic):
        return f"not an MCAP file ({size} bytes; {type(cause).__name__}: {cause})"
    with open(path, "rb") as f:
        f.seek(offset)
        head = f.read(9)
    if len(head) < 9:
        return (f"the file ends ({size} bytes) before the next record, without a footer "
                f"(truncated, or its writer never closed it)")
    opcode, length = struct.unpack("<BQ", head)
    try:
        name = Opcode(opcode).name
    except ValueError:
        name = f"unknown opcode 0x{opcode:02x}"
    if offset + 9 + length > size:
        return (f"{name} record of {length} bytes extends past the end of the file ({size} bytes): "
                f"the file is truncated")
    return f"{name} record of {length} bytes is corrupt ({type(cause).__name__}: {cause})"


# What the stream reader raises on a damaged file (ValueError covers CRCValidationError and
# UnicodeDecodeError; a record's length is capped at the file's size, so no huge allocation).
_READ_ERRORS = (mcap.exceptions.McapError, struct.error, ValueError, zstandard.ZstdError, EOFError, IndexError)


def read_raw(path: Path, salvage: bool) -> RawFile:
    """Schemas, channels, messages and metadata of a file; stops at the first break."""
    raw = RawFile()
    with open(path, "rb") as f:
        offset = 0
        try:
            reader = StreamReader(f, emit_chunks=True, validate_crcs=True,
                                  record_size_limit=max(path.stat().st_size, 1 << 20))
            for record in reader.records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                else:
                    inner = [record]
                for rec in inner:
                    if isinstance(rec, Schema):
                        raw.schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        raw.channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        raw.messages.append(rec)
                    elif isinstance(rec, Metadata):
                        raw.metadata[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Footer):
                        return raw
                offset = f.tell()
            raise EOFError("the records end without a footer")
        except _READ_ERRORS as cause:
            if offset == 0 and not isinstance(cause, mcap.exceptions.InvalidMagic) and path.stat().st_size >= 8:
                offset = 8  # the magic was fine: the first record broke
            problem = _describe_break(path, offset, cause)
            if isinstance(cause, mcap.exceptions.InvalidMagic):
                raise McapError(path, problem, 0) from cause  # nothing to salvage
            if not salvage:
                raise McapError(path, f"{problem}; {len(raw.messages)} complete messages precede it "
                                      "(read with salvage=True / --salvage to keep them)", offset) from cause
            log.warning("%s at byte %d: %s; salvaged %d complete messages before it",
                        path, offset, problem, len(raw.messages))
            return raw


def mcap_files(paths: Iterable[str | os.PathLike], salvage: bool) -> list[Path]:
    """Files as given; a folder's ``*.mcap``, and its unfinished ``*.mcap.part`` when salvaging."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            out.append(p)
            continue
        out += sorted(p.glob(f"*{MCAP_SUFFIX}"))
        parts = sorted(p.glob(f"*{MCAP_SUFFIX}{PART_SUFFIX}"))
        if salvage:
            out += parts
        elif parts:
            log.warning("%s: skipping %d unfinished .part file(s) (%s); salvage=True reads them",
                        p, len(parts), ", ".join(f.name for f in parts))
    return out

