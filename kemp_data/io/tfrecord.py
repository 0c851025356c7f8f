"""TFRecord framing: a streaming reader that verifies both CRCs, and an atomic writer.

Format (WOMD spec §12): records concatenated with no file header; each record is
``uint64 length | uint32 masked_crc32c(length bytes) | payload | uint32 masked_crc32c(payload)``,
little-endian. Nothing here knows what the payload is.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Generator, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import google_crc32c

from kemp_data.io.atomic import atomic_path
from kemp_data.io.crc import crc32c_combine
from kemp_data.io.fs import as_input, input_size, open_input
from kemp_data.io.stats import ReadStats, Span

_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")
_MASK_DELTA = 0xA282EAD8
_CHUNK = 1 << 20  # the scan window after a bad header
# Small reads (headers, footers) ask for exactly what they need (the file object buffers them); payloads are
# then read straight into their own bytes object.
_READ_AHEAD = 0
# The most one read asks for: a file object allocates what it is asked for before reading, so a corrupt but
# CRC-valid length near MAX_RECORD_BYTES would otherwise allocate gigabytes for a file of a few bytes.
_MAX_READ = 16 << 20
# A length above this is treated as corruption rather than an attempt to allocate it (WOMD records are ~1 MB).
MAX_RECORD_BYTES = 1 << 31


class TFRecordError(ValueError):
    """A TFRecord file is corrupt or truncated; the message names the file and byte offset."""


def crc32c(data: bytes | bytearray | memoryview) -> int:
    return google_crc32c.value(bytes(data))


def _mask(c: int) -> int:
    return ((((c >> 15) | (c << 17)) & 0xFFFFFFFF) + _MASK_DELTA) & 0xFFFFFFFF


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """CRC-32C (Castagnoli) of `data`, masked as TFRecord does."""
    return _mask(crc32c(data))


@dataclass(frozen=True)
class Record:
    index: int  # position of the record among the records read from this file
    offset: int  # byte offset of the record's header in the file
    payload: bytes


class _ChecksumStream:
    """Reads a binary file forward only, with a look-ahead buffer, and checksums every byte exactly once."""

    def __init__(self, f: BinaryIO, start: int = 0, end: int | None = None) -> None:
        # Reads bytes [start, end) of the file (to its end when `end` is None); `f` is positioned at `start`.
        self._f = f
        self._buf = bytearray()
        self._start = 0  # read position inside self._buf
        self._pos = start  # file offset of self._buf[self._start]
        self._left = end - start if end is not None else None  # bytes not yet read from the file
        self._crc = 0  # CRC-32C of every byte read from the file so far
        self.last_crc: int | None = None  # CRC-32C of what the last take() returned, when it was computed
        self._eof = False

    @property
    def offset(self) -> int:
        return self._pos

    def _fill(self, n: int) -> None:
        if len(self._buf) - self._start >= n or self._eof:
            return
        del self._buf[: self._start]  # compact only when more bytes are needed
        self._start = 0
        while len(self._buf) < n and not self._eof:
            chunk = self._read(max(_READ_AHEAD, n - len(self._buf)))
            if not chunk:
                break
            self._crc = google_crc32c.extend(self._crc, chunk)
            self._buf += chunk

    def _read(self, want: int) -> bytes:
        """At most `want` (and at most _MAX_READ) bytes from the file, within the stream's end; b"" at the end."""
        want = min(want, _MAX_READ) if self._left is None else min(want, _MAX_READ, self._left)
        chunk = self._f.read(want) if want > 0 else b""
        if not chunk:
            self._eof = True
        elif self._left is not None:
            self._left -= len(chunk)
        return chunk

    def peek(self, n: int) -> bytes:
        self._fill(n)
        return bytes(memoryview(self._buf)[self._start : self._start + n])

    def take(self, n: int) -> bytes:
        have = len(self._buf) - self._start
        self.last_crc = None
        if n <= have:
            out = self.peek(n)
            self._start += n
            self._pos += n
            return out
        # A payload larger than the look-ahead: what is buffered, then the rest read straight from the file
        # and checksummed as it arrives (one copy of the payload instead of three).
        parts = [bytes(memoryview(self._buf)[self._start :])] if have else []
        self._buf.clear()
        self._start = 0
        need = n - have
        while need > 0 and not self._eof:
            chunk = self._read(need)
            if not chunk:
                break
            # One CRC pass per chunk serves both the record's check and the file's CRC (combined in).
            chunk_crc = google_crc32c.value(chunk)
            self._crc = crc32c_combine(self._crc, chunk_crc, len(chunk))
            if not parts:
                self.last_crc = chunk_crc
            parts.append(chunk)
            need -= len(chunk)
        if len(parts) > 1:
            self.last_crc = None
        out = parts[0] if len(parts) == 1 else b"".join(parts)
        self._pos += len(out)
        return out

    def advance(self, n: int) -> None:
        self._fill(n)
        n = min(n, len(self._buf) - self._start)
        self._start += n
        self._pos += n

    def at_end(self) -> bool:
        self._fill(1)
        return len(self._buf) - self._start == 0

    def hexdigest(self) -> str:
        """CRC-32C of the whole file (reads what is left)."""
        while not self._eof:
            self._fill(len(self._buf) - self._start + _CHUNK)
        return f"{self._crc:08x}"


def read_tfrecord(
    path: str | os.PathLike[str],  # a local path or an fsspec URL (kemp_data.io.fs)
    *,
    skip_corrupt: bool = False,
    stats: ReadStats | None = None,
    span: Span | None = None,
) -> Generator[Record, None, None]:
    """Yield the records of a TFRecord file one at a time (constant memory: one record buffered).

    A bad CRC or a truncated record raises `TFRecordError` naming the file and the byte offset. With
    `skip_corrupt`, a record whose payload CRC fails is skipped; after a bad length CRC the reader scans
    forward to the next position whose header checks out; a truncated tail ends the file. Skips are
    counted in `stats.skipped`.

    `span` reads only the records in bytes [span.start, span.end) (record boundaries found by
    `index_tfrecord`); record indices and offsets stay those of the whole file, and `stats.crc32c` is then
    the CRC-32C of the span's bytes (`kemp_data.io.crc.crc32c_combine` joins consecutive spans).
    """
    path = as_input(path)
    stats = stats if stats is not None else ReadStats()
    with open_input(path) as f:
        if span is not None:
            f.seek(span.start)
        s = _ChecksumStream(f) if span is None else _ChecksumStream(f, span.start, span.end)
        index = 0 if span is None else span.first_record
        while not s.at_end():
            offset = s.offset
            header = s.peek(_HEADER.size)
            if len(header) < _HEADER.size:
                if skip_corrupt:
                    stats.skip(offset, f"truncated record header ({len(header)} of {_HEADER.size} bytes at the end)")
                    s.advance(len(header))
                    break
                raise TFRecordError(f"{path}: truncated record header at byte {offset}")
            length, length_crc = _HEADER.unpack(header)
            if masked_crc32c(header[:8]) != length_crc or length > MAX_RECORD_BYTES:
                if not skip_corrupt:
                    if masked_crc32c(header[:8]) != length_crc:
                        raise TFRecordError(f"{path}: bad length CRC in record header at byte {offset}")
                    raise TFRecordError(f"{path}: record at byte {offset} claims {length:,} payload bytes, more than "
                                        f"the {MAX_RECORD_BYTES:,} a record may hold (its length CRC is valid: a "
                                        "damaged or hostile file)")
                _resync(s)
                why = "bad length CRC" if masked_crc32c(header[:8]) != length_crc else f"absurd length {length:,}"
                stats.skip(offset, f"{why}; {s.offset - offset:,} bytes skipped to the next valid header")
                continue
            s.advance(_HEADER.size)
            payload = s.take(length)
            payload_crc = s.last_crc  # computed while reading, when the payload was read straight
            footer = s.take(_FOOTER.size)
            if len(payload) < length or len(footer) < _FOOTER.size:
                if skip_corrupt:
                    stats.skip(offset, f"truncated record (header says {length:,} payload bytes, file ends at byte "
                                       f"{s.offset:,})")
                    break
                raise TFRecordError(
                    f"{path}: truncated record at byte {offset} (header says {length} payload bytes, "
                    f"file ends at byte {s.offset})"
                )
            if _mask(payload_crc if payload_crc is not None else crc32c(payload)) != _FOOTER.unpack(footer)[0]:
                if skip_corrupt:
                    stats.skip(offset, "bad payload CRC")
                    continue
                raise TFRecordError(f"{path}: bad payload CRC in record at byte {offset}")
            stats.records += 1
            stats.bytes_read = s.offset
            yield Record(index=index, offset=offset, payload=payload)
            index += 1
        stats.bytes_read = s.offset
        stats.crc32c = s.hexdigest()


def _resync(s: _ChecksumStream) -> None:
    """Advance byte by byte until a 12-byte window is a valid record header, or to the end of the file."""
    s.advance(1)
    while True:
        window = s.peek(_CHUNK + _HEADER.size)
        if len(window) < _HEADER.size:
            s.advance(len(window))
            return
        for i in range(len(window) - _HEADER.size + 1):
            length, crc = _HEADER.unpack_from(window, i)
            if length <= MAX_RECORD_BYTES and masked_crc32c(window[i : i + 8]) == crc:
                s.advance(i)
                return
        s.advance(len(window) - _HEADER.size + 1)


def encode_record(payload: bytes) -> bytes:
    """The framed bytes of one record."""
    length = struct.pack("<Q", len(payload))
    return length + struct.pack("<I", masked_crc32c(length)) + payload + struct.pack("<I", masked_crc32c(payload))


def write_tfrecord(path: str | os.PathLike[str], payloads: Iterable[bytes], *, overwrite: bool = False) -> int:
    """Write payloads as a TFRecord file, atomically (temporary name, then rename). Returns the record count."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists (pass overwrite=True to replace it)")
    n = 0
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        for payload in payloads:
            f.write(encode_record(payload))
            n += 1
    return n


def index_tfrecord(path: str | os.PathLike[str]) -> list[int] | None:
    """Byte offsets of every record of a TFRecord file, found by reading only the 12-byte headers.

    Returns None when the framing is not clean (a bad length CRC, an absurd length, a truncated record):
    such a file is then read whole, from the start, where the reader's own error handling applies.
    Payload CRCs are not checked here (the reader checks them).
    """
    offsets: list[int] = []
    src = as_input(path)
    size = input_size(src)
    with open_input(src) as f:
        pos = 0
        while pos < size:
            f.seek(pos)
            header = f.read(_HEADER.size)
            if len(header) < _HEADER.size:
                return None
            length, length_crc = _HEADER.unpack(header)
            if masked_crc32c(header[:8]) != length_crc or length > MAX_RECORD_BYTES:
                return None
            end = pos + _HEADER.size + length + _FOOTER.size
            if end > size:
                return None
            offsets.append(pos)
            pos = end
    return offsets


def split_spans(offsets: list[int], size: int, pieces: int) -> list[Span]:
    """Cut a file's records (offsets from `index_tfrecord`, file size `size`) into at most `pieces`
    consecutive spans of nearly equal record counts, together covering the whole file."""
    n = len(offsets)
    pieces = max(1, min(pieces, n))
    cuts = [round(i * n / pieces) for i in range(pieces + 1)]
    bounds = [*offsets, size]
    return [Span(bounds[a], bounds[b], a, b - a) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]


def file_spans(path: str | os.PathLike[str], *, pieces: int | None = None,
               max_records: int | None = None) -> list[Span] | None:
    """Cut a TFRecord file into consecutive record spans of nearly equal record counts, found by reading only
    its record headers: at most `pieces` spans, or spans of at most `max_records` records. None when its framing
    is not clean or it holds no record (read it whole: the reader's own error handling applies)."""
    if (pieces is None) == (max_records is None):
        raise ValueError("give pieces or max_records")
    offsets = index_tfrecord(path)
    if not offsets:
        return None
    n = pieces if pieces is not None else -(-len(offsets) // max(1, int(max_records or 1)))
    return split_spans(offsets, input_size(as_input(path)), n)
