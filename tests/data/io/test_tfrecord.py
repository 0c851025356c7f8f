"""TFRecord framing (WOMD spec §12): CRC-32C, the spec's test vectors, round trips and every corruption."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from kemp_data.io.tfrecord import (
    ReadStats,
    TFRecordError,
    crc32c,
    encode_record,
    masked_crc32c,
    read_tfrecord,
    write_tfrecord,
)

# ---------------------------------------------------------------------------------------------------------
# CRC and the spec's test vectors


def test_crc32c_check_value() -> None:
    # The standard CRC-32C check value (spec §12).
    assert crc32c(b"123456789") == 0xE3069283


def test_masked_crc_of_empty_payload() -> None:
    assert masked_crc32c(b"") == 0xA282EAD8


def test_mask_formula() -> None:
    # mask(c) = rotate right by 15 bits, plus 0xA282EAD8, mod 2^32 (spec §12).
    for data in (b"", b"a", b"hello", bytes(range(256))):
        c = crc32c(data)
        rotated = ((c >> 15) | (c << 17)) & 0xFFFFFFFF
        assert masked_crc32c(data) == (rotated + 0xA282EAD8) & 0xFFFFFFFF


def test_hello_record_bytes_from_spec() -> None:
    expected = bytes.fromhex("0500000000000000" "eab2043e" "68656c6c6f" "bb1f1c19")
    assert encode_record(b"hello") == expected


def test_empty_record_layout() -> None:
    rec = encode_record(b"")
    assert len(rec) == 16
    assert rec[:8] == bytes(8)
    assert struct.unpack("<I", rec[8:12])[0] == masked_crc32c(bytes(8))
    assert struct.unpack("<I", rec[12:])[0] == 0xA282EAD8


# ---------------------------------------------------------------------------------------------------------
# Round trips


@pytest.mark.parametrize(
    "payloads",
    [
        [],
        [b""],
        [b"hello"],
        [b"", b"x", b"", b""],
        [bytes([i % 256]) * i for i in range(300)],
        [bytes(range(256)) * 4000],  # one ~1 MB record, larger than the reader's 1 MiB chunk
    ],
    ids=["no-records", "one-empty", "hello", "empties-mixed", "300-records", "1mb-record"],
)
def test_write_read_round_trip(tmp_path: Path, payloads: list[bytes], check_crc32c) -> None:
    path = tmp_path / "data.tfrecord"
    assert write_tfrecord(path, payloads) == len(payloads)
    assert path.read_bytes() == b"".join(encode_record(p) for p in payloads)
    stats = ReadStats()
    records = list(read_tfrecord(path, stats=stats))
    assert [r.payload for r in records] == payloads
    assert [r.index for r in records] == list(range(len(payloads)))
    offsets, pos = [], 0
    for p in payloads:
        offsets.append(pos)
        pos += 16 + len(p)
    assert [r.offset for r in records] == offsets
    assert stats.records == len(payloads)
    assert stats.skipped == 0
    assert stats.bytes_read == path.stat().st_size
    check_crc32c(stats, path)


def test_write_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "data.tfrecord"
    write_tfrecord(path, [b"first"])
    with pytest.raises(FileExistsError, match="overwrite=True"):
        write_tfrecord(path, [b"second"])
    assert [r.payload for r in read_tfrecord(path)] == [b"first"]
    write_tfrecord(path, [b"second"], overwrite=True)
    assert [r.payload for r in read_tfrecord(path)] == [b"second"]
    assert [p.name for p in tmp_path.iterdir()] == ["data.tfrecord"]  # no temporary file left behind


def test_write_failure_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "data.tfrecord"

    def payloads():
        yield b"one"
        raise RuntimeError("source failed")

    with pytest.raises(RuntimeError, match="source failed"):
        write_tfrecord(path, payloads())
    assert list(tmp_path.iterdir()) == []


def test_reader_streams_lazily(tmp_path: Path, check_crc32c) -> None:
    path = tmp_path / "data.tfrecord"
    write_tfrecord(path, [b"a", b"b"])
    stats = ReadStats()
    it = read_tfrecord(path, stats=stats)
    assert next(it).payload == b"a"
    assert stats.crc32c == ""  # filled only once the file has been read to its end
    assert list(it)[0].payload == b"b"
    check_crc32c(stats, path)


# ---------------------------------------------------------------------------------------------------------
# The real scenario file


def test_real_file_framing(real_womd: Path, check_crc32c) -> None:
    stats = ReadStats()
    records = list(read_tfrecord(real_womd, stats=stats))
    assert len(records) == 1
    assert len(records[0].payload) == 952947
    raw = real_womd.read_bytes()
    assert raw[:8] == bytes.fromhex("738a0e0000000000")
    assert struct.unpack("<I", raw[8:12])[0] == 0x11443719
    assert stats.records == 1
    assert stats.bytes_read == len(raw) == 952947 + 16
    check_crc32c(stats, raw)


def _crc32c_by_the_book(data: bytes) -> int:
    """CRC-32C as spec §12 defines it (reflected polynomial 0x82F63B78, init and final XOR 0xFFFFFFFF), bit by
    bit: an oracle independent of google-crc32c."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


@pytest.mark.parametrize("data", [b"", b"123456789", b"hello", bytes(range(256)) * 3],
                         ids=["empty", "check-string", "hello", "all-bytes"])
def test_crc32c_matches_the_definition(data: bytes) -> None:
    assert crc32c(data) == _crc32c_by_the_book(data)


def test_read_stats_checksum_of_a_multi_chunk_file(tmp_path: Path) -> None:
    # The whole-file CRC-32C is accumulated chunk by chunk while streaming; check it over > 2 MiB.
    path = tmp_path / "big.tfrecord"
    write_tfrecord(path, [bytes([i]) * 700_000 for i in range(4)])
    stats = ReadStats()
    assert len(list(read_tfrecord(path, stats=stats))) == 4
    assert stats.crc32c == f"{crc32c(path.read_bytes()):08x}"  # one call over the whole file
    assert stats.bytes_read == path.stat().st_size == 4 * 700_016


def test_real_file_rewritten_is_identical(real_womd: Path, tmp_path: Path) -> None:
    payloads = [r.payload for r in read_tfrecord(real_womd)]
    out = tmp_path / "copy.tfrecord"
    write_tfrecord(out, payloads)
    assert out.read_bytes() == real_womd.read_bytes()


# ---------------------------------------------------------------------------------------------------------
# Corruption. The file has records A, B, C; B (at byte OFFSET_B) is damaged in each way.

A, B, C = b"first record", b"second record, the one that gets damaged", b"third"
OFFSET_B = 16 + len(A)
OFFSET_C = OFFSET_B + 16 + len(B)


def _flip(data: bytes, pos: int) -> bytes:
    out = bytearray(data)
    out[pos] ^= 0x40
    return bytes(out)


def _good() -> bytes:
    return encode_record(A) + encode_record(B) + encode_record(C)


# name → (damaged bytes, error message pattern (with the offset), payloads read with skip_corrupt, skipped)
CORRUPTIONS = {
    "bad-payload-crc": (_flip(_good(), OFFSET_B + 12 + 3), rf"bad payload CRC in record at byte {OFFSET_B}\b",
                        [A, C], 1),
    "bad-footer-bytes": (_flip(_good(), OFFSET_C - 1), rf"bad payload CRC in record at byte {OFFSET_B}\b",
                         [A, C], 1),
    "bad-length-crc": (_flip(_good(), OFFSET_B + 9), rf"bad length CRC in record header at byte {OFFSET_B}\b",
                       [A, C], 1),
    "bad-length-bytes": (_flip(_good(), OFFSET_B + 0), rf"bad length CRC in record header at byte {OFFSET_B}\b",
                         [A, C], 1),
    "truncated-header": (_good()[: OFFSET_B + 5], rf"truncated record header at byte {OFFSET_B}\b", [A], 1),
    "truncated-payload": (_good()[: OFFSET_B + 12 + 7], rf"truncated record at byte {OFFSET_B}\b", [A], 1),
    "truncated-footer": (_good()[: OFFSET_C - 2], rf"truncated record at byte {OFFSET_B}\b", [A], 1),
}


@pytest.mark.parametrize("name", list(CORRUPTIONS), ids=list(CORRUPTIONS))
def test_corruption_raises_naming_file_and_offset(tmp_path: Path, name: str) -> None:
    data, pattern, _, _ = CORRUPTIONS[name]
    path = tmp_path / f"{name}.tfrecord"
    path.write_bytes(data)
    got = []
    with pytest.raises(TFRecordError, match=pattern) as info:
        for rec in read_tfrecord(path):
            got.append(rec.payload)
    assert str(info.value).startswith(f"{path}: ")
    assert got == [A]  # records before the damage were delivered


@pytest.mark.parametrize("name", list(CORRUPTIONS), ids=list(CORRUPTIONS))
def test_skip_corrupt_keeps_the_good_records(tmp_path: Path, name: str, check_crc32c) -> None:
    data, _, expected, skipped = CORRUPTIONS[name]
    path = tmp_path / f"{name}.tfrecord"
    path.write_bytes(data)
    stats = ReadStats()
    records = list(read_tfrecord(path, skip_corrupt=True, stats=stats))
    assert [r.payload for r in records] == expected
    assert stats.skipped == skipped
    assert stats.records == len(expected)
    check_crc32c(stats, data)  # of the whole file, damage included
    if expected[-1:] == [C]:
        assert records[-1].offset == OFFSET_C  # resynchronized on the true header of C


def test_resync_after_bad_length_crc_skips_several_damaged_headers(tmp_path: Path) -> None:
    # Two consecutive records with damaged headers: the reader scans to the next true header each time.
    payloads = [b"r%d" % i * (i + 3) for i in range(6)]
    chunks = [encode_record(p) for p in payloads]
    chunks[2] = _flip(chunks[2], 10)
    chunks[4] = _flip(chunks[4], 2)
    path = tmp_path / "d.tfrecord"
    path.write_bytes(b"".join(chunks))
    stats = ReadStats()
    got = [r.payload for r in read_tfrecord(path, skip_corrupt=True, stats=stats)]
    assert got == [payloads[0], payloads[1], payloads[3], payloads[5]]
    assert stats.skipped == 2
    with pytest.raises(TFRecordError, match=rf"bad length CRC in record header at byte {len(b''.join(chunks[:2]))}"):
        list(read_tfrecord(path))


def test_implausible_length_is_corruption(tmp_path: Path) -> None:
    # A header whose CRC is right but whose length is absurd is not allocated but treated as corruption.
    length = struct.pack("<Q", 1 << 40)
    path = tmp_path / "huge.tfrecord"
    path.write_bytes(length + struct.pack("<I", masked_crc32c(length)) + b"xyz")
    with pytest.raises(TFRecordError, match=rf"{path.name}: record at byte 0 claims 1,099,511,627,776 payload bytes, "
                                            r"more than the 2,147,483,648 a record may hold \(its length CRC is valid"):
        list(read_tfrecord(path))
    stats = ReadStats()
    assert list(read_tfrecord(path, skip_corrupt=True, stats=stats)) == []
    assert stats.skipped == 1


def test_garbage_file_with_skip_corrupt_yields_nothing(tmp_path: Path) -> None:
    path = tmp_path / "garbage.tfrecord"
    path.write_bytes(bytes(range(256)) * 10)
    stats = ReadStats()
    assert list(read_tfrecord(path, skip_corrupt=True, stats=stats)) == []
    assert stats.skipped >= 1
    assert stats.bytes_read == 2560


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        list(read_tfrecord(tmp_path / "absent.tfrecord"))
