"""Fuzzing the TFRecord reader: random files and valid files with mutations, read strictly and with skip_corrupt.

Strict reading yields exactly the records a by-the-spec reference parse of the (mutated) bytes finds, and
where that parse stops short of the end of the file it raises `TFRecordError` naming the file and the byte
offset. With `skip_corrupt` it never raises for corruption, yields only records whose both CRCs verify at
the offset it reports, and counts the skips. Every read is bounded in time and memory. End to end, a
corrupted file through `kemp-preprocess womd` is one `error:` line naming the file and the record's offset.

The default run is short and reproducible (derandomized, no example database); the longer variant is marked
`fuzz_long` and runs only when asked for (`pytest -m fuzz_long`, or KEMP_FUZZ_LONG=1).
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import struct
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kemp_data.io.crc import combine_hex
from kemp_data.io.tfrecord import (
    MAX_RECORD_BYTES,
    ReadStats,
    TFRecordError,
    crc32c,
    encode_record,
    index_tfrecord,
    masked_crc32c,
    read_tfrecord,
    split_spans,
)


def _settings(n: int) -> settings:
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Fail (instead of hanging the test run) if the block takes longer than `seconds`."""

    def expired(signum: int, frame: object) -> None:
        raise AssertionError(f"the reader did not finish within {seconds} s (a hang?)")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# ---------------------------------------------------------------------------------------------------------
# A reference parse, straight from the spec, over the whole file in memory


def reference_parse(data: bytes) -> tuple[list[tuple[int, bytes]], int | None]:
    """(offset, payload) of each record from the start, and the offset where the framing breaks (None: clean)."""
    out, pos = [], 0
    while pos < len(data):
        if pos + 12 > len(data):
            return out, pos
        (length,) = struct.unpack_from("<Q", data, pos)
        if masked_crc32c(data[pos : pos + 8]) != struct.unpack_from("<I", data, pos + 8)[0]:
            return out, pos
        if length > MAX_RECORD_BYTES or pos + 16 + length > len(data):
            return out, pos
        payload = data[pos + 12 : pos + 12 + length]
        if masked_crc32c(payload) != struct.unpack_from("<I", data, pos + 12 + length)[0]:
            return out, pos
        out.append((pos, payload))
        pos += 16 + length
    return out, None


def verifies_at(data: bytes, offset: int, payload: bytes) -> bool:
    """True if the bytes at offset are exactly the framed record of payload (both CRCs verify)."""
    return data[offset : offset + 16 + len(payload)] == encode_record(payload)


# ---------------------------------------------------------------------------------------------------------
# Inputs: payload lists and their files, with one or more mutations

_PAYLOADS = st.lists(st.binary(max_size=200), min_size=1, max_size=6)


@st.composite
def mutated_file(draw: st.DrawFn) -> tuple[list[bytes], bytes, bytes, str]:
    """(payloads, original file, mutated file, mutation kind)."""
    payloads = draw(_PAYLOADS)
    data = b"".join(encode_record(p) for p in payloads)
    offsets = np.cumsum([0] + [16 + len(p) for p in payloads]).tolist()
    kind = draw(st.sampled_from(["flip", "delete", "insert", "truncate", "length", "length-fixed-crc",
                                 "duplicate", "concatenate", "overwrite"]))
    b = bytearray(data)
    if kind == "flip":
        for _ in range(draw(st.integers(1, 3))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "delete":
        i = draw(st.integers(0, len(b) - 1))
        del b[i : i + draw(st.integers(1, 20))]
    elif kind == "insert":
        i = draw(st.integers(0, len(b)))
        b[i:i] = draw(st.binary(min_size=1, max_size=20))
    elif kind == "truncate":
        del b[draw(st.integers(0, len(b) - 1)) :]
    elif kind in ("length", "length-fixed-crc"):
        k = draw(st.integers(0, len(payloads) - 1))
        length = draw(st.one_of(st.integers(0, 300), st.sampled_from([MAX_RECORD_BYTES, MAX_RECORD_BYTES + 1,
                                                                       2**32, 2**63, 2**64 - 1]),
                                st.integers(0, 2**64 - 1)))
        head = struct.pack("<Q", length)
        b[offsets[k] : offsets[k] + 8] = head
        if kind == "length-fixed-crc":
            b[offsets[k] + 8 : offsets[k] + 12] = struct.pack("<I", masked_crc32c(head))
    elif kind == "duplicate":
        k = draw(st.integers(0, len(payloads) - 1))
        rec = data[offsets[k] : offsets[k + 1]]
        at = offsets[draw(st.integers(0, len(payloads)))]
        b[at:at] = rec
    elif kind == "concatenate":
        b += data[: draw(st.integers(0, len(data)))]
    else:  # a run of random bytes over part of the file
        i = draw(st.integers(0, len(b) - 1))
        junk = draw(st.binary(min_size=1, max_size=40))
        b[i : i + len(junk)] = junk
    return payloads, data, bytes(b), kind


# ---------------------------------------------------------------------------------------------------------
# The properties


def _read_strict(path: Path) -> tuple[list, TFRecordError | None, ReadStats]:
    got, stats = [], ReadStats()
    try:
        with time_limit(10):
            for rec in read_tfrecord(path, stats=stats):
                got.append(rec)
    except TFRecordError as exc:
        return got, exc, stats
    return got, None, stats


def check_strict(path: Path, data: bytes) -> None:
    expected, broken_at = reference_parse(data)
    got, error, stats = _read_strict(path)
    assert [(r.offset, r.payload) for r in got] == expected
    assert [r.index for r in got] == list(range(len(expected)))
    if broken_at is None:
        assert error is None
        assert stats.records == len(expected) and stats.bytes_read == len(data)
        assert stats.crc32c == f"{crc32c(data):08x}"
    else:
        assert error is not None, "corrupt bytes were read without an error"
        message = str(error)
        assert message.startswith(f"{path}: "), message
        assert re.search(rf"at byte {broken_at}\b", message), (message, broken_at)


def check_skip_corrupt(path: Path, data: bytes) -> list[bytes]:
    stats = ReadStats()
    with time_limit(10):
        got = list(read_tfrecord(path, skip_corrupt=True, stats=stats))  # never raises for corruption
    end = 0
    for rec in got:
        assert rec.offset >= end, "records overlap"
        assert verifies_at(data, rec.offset, rec.payload), f"record at byte {rec.offset} does not verify"
        end = rec.offset + 16 + len(rec.payload)
    assert [r.index for r in got] == list(range(len(got)))
    assert stats.records == len(got)
    expected, broken_at = reference_parse(data)
    if broken_at is None:
        assert stats.skipped == 0 and [(r.offset, r.payload) for r in got] == expected
    else:
        assert stats.skipped >= 1
        assert [(r.offset, r.payload) for r in got][: len(expected)] == expected  # everything before the damage
    assert stats.bytes_read == len(data) and stats.crc32c == f"{crc32c(data):08x}"
    return [r.payload for r in got]


def _check_all(tmp_path: Path, payloads: list[bytes], original: bytes, data: bytes, kind: str) -> None:
    path = tmp_path / "fuzz.tfrecord"
    path.write_bytes(data)
    check_strict(path, data)
    kept = check_skip_corrupt(path, data)
    if kind == "flip" and len(data) == len(original):
        # Bit flips damage whole records only: every record none of whose bytes changed is recovered.
        offsets = np.cumsum([0] + [16 + len(p) for p in payloads])
        hit = {int(np.searchsorted(offsets, i, "right") - 1) for i in range(len(data)) if data[i] != original[i]}
        assert kept == [p for k, p in enumerate(payloads) if k not in hit]


@_settings(300)
@given(mutated_file())
def test_mutated_files(tmp_path: Path, case: tuple[list[bytes], bytes, bytes, str]) -> None:
    _check_all(tmp_path, *case)


@_settings(100)
@given(st.binary(max_size=300))
def test_random_files(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "random.tfrecord"
    path.write_bytes(data)
    check_strict(path, data)
    check_skip_corrupt(path, data)


@_settings(50)
@given(_PAYLOADS)
def test_intact_files_read_back_exactly(tmp_path: Path, payloads: list[bytes]) -> None:
    data = b"".join(encode_record(p) for p in payloads)
    path = tmp_path / "intact.tfrecord"
    path.write_bytes(data)
    check_strict(path, data)
    assert check_skip_corrupt(path, data) == payloads


@_settings(200)
@given(mutated_file(), st.integers(1, 4))
def test_spans_read_what_the_whole_file_reads(tmp_path: Path, case: tuple[list[bytes], bytes, bytes, str],
                                              max_records: int) -> None:
    """`--records-per-shard` cuts files at the offsets `index_tfrecord` finds: on any (mutated) file, either
    the index refuses (the framing is damaged) or reading the spans one by one gives the records, errors
    and CRC-32C of one strict read of the whole file."""
    _, _, data, _ = case
    path = tmp_path / "spans.tfrecord"
    path.write_bytes(data)
    expected, broken_at = reference_parse(data)
    with time_limit(10):
        offsets = index_tfrecord(path)
    if offsets is None:
        assert broken_at is not None, "a cleanly framed file was refused"
        return
    assert offsets[: len(expected)] == [o for o, _ in expected]  # (the index does not check payload CRCs)
    whole, whole_error, whole_stats = _read_strict(path)
    got: list = []
    crcs: list[tuple[str, int]] = []
    error = None
    for span in split_spans(offsets, len(data), -(-len(offsets) // max_records)) if offsets else []:
        stats = ReadStats()
        try:
            got.extend(read_tfrecord(path, stats=stats, span=span))
        except TFRecordError as exc:
            error = exc
            break
        assert stats.records == span.records
        crcs.append((stats.crc32c, span.end - span.start))
    assert [(r.index, r.offset, r.payload) for r in got] == [(r.index, r.offset, r.payload) for r in whole]
    assert (error is None) == (whole_error is None)
    if error is not None:
        assert str(error) == str(whole_error)  # the same file, record and byte offset
    elif offsets:
        assert combine_hex(crcs) == whole_stats.crc32c


@pytest.mark.fuzz_long
@_settings(20_000)
@given(mutated_file())
def test_mutated_files_long(request: pytest.FixtureRequest, tmp_path: Path,
                            case: tuple[list[bytes], bytes, bytes, str]) -> None:
    if "fuzz_long" not in (request.config.option.markexpr or "") and not os.environ.get("KEMP_FUZZ_LONG"):
        pytest.skip("long fuzz run: select it with -m fuzz_long (or KEMP_FUZZ_LONG=1)")
    _check_all(tmp_path, *case)


# ---------------------------------------------------------------------------------------------------------
# Bounded work


@pytest.mark.parametrize("skip_corrupt", [False, True], ids=["strict", "skip-corrupt"])
@pytest.mark.parametrize("length", [MAX_RECORD_BYTES, MAX_RECORD_BYTES - 1, 1 << 30, 100_000_000])
def test_huge_length_with_a_valid_crc_allocates_little(tmp_path: Path, length: int, skip_corrupt: bool) -> None:
    # Found by the fuzzing: a CRC-valid header claiming ~2 GB in a file of a few bytes made the reader ask the
    # file object for 2 GB in one read, which allocates it first (2.1 GB traced for a 42-byte file).
    head = struct.pack("<Q", length)
    path = tmp_path / "huge.tfrecord"
    path.write_bytes(head + struct.pack("<I", masked_crc32c(head)) + b"xyz" * 10)
    tracemalloc.start()
    try:
        with time_limit(10):
            if skip_corrupt:
                stats = ReadStats()
                assert list(read_tfrecord(path, skip_corrupt=True, stats=stats)) == []
                assert stats.skipped == 1
            else:
                with pytest.raises(TFRecordError, match=rf"^{re.escape(str(path))}: truncated record at byte 0 "):
                    list(read_tfrecord(path))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 << 20, f"{peak / 1e6:.0f} MB allocated to read a 42-byte file"


def test_skip_corrupt_over_a_large_garbage_file_is_linear(tmp_path: Path) -> None:
    path = tmp_path / "garbage.tfrecord"
    data = np.random.default_rng(0).integers(0, 256, 3 << 20, dtype=np.uint8).tobytes()
    path.write_bytes(data + encode_record(b"the one record"))
    stats = ReadStats()
    with time_limit(30):
        got = list(read_tfrecord(path, skip_corrupt=True, stats=stats))
    assert [r.payload for r in got] == [b"the one record"] and got[0].offset == len(data)
    assert stats.bytes_read == len(data) + 30


# ---------------------------------------------------------------------------------------------------------
# End to end: a corrupted file through kemp-preprocess womd


@pytest.fixture(scope="module")
def scenario_payloads() -> list[bytes]:
    from kemp_data.womd.synthetic import make_scenario

    return [make_scenario(s, num_tracks=6, num_map_points=150, num_to_predict=2).SerializeToString()
            for s in range(4)]


def _run_cli(*args: str | Path):
    from click.testing import CliRunner

    from kemp_cli.preprocess import main

    return CliRunner().invoke(main, ["womd", *(str(a) for a in args), "-q"], catch_exceptions=False)


def _folder_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(
    ("damage", "record", "message", "survivors"),
    [
        ("payload", 1, "bad payload CRC in record at byte {offset}", [0, 2, 3]),
        ("header", 2, "bad length CRC in record header at byte {offset}", [0, 1, 3]),
        ("footer", 3, "bad payload CRC in record at byte {offset}", [0, 1, 2]),
        ("truncate", 2, r"truncated record at byte {offset} \(header says \d+ payload bytes, file ends at byte \d+\)",
         [0, 1]),
    ],
    ids=["payload", "header", "footer", "truncated"],
)
def test_corrupted_file_through_the_cli(tmp_path: Path, scenario_payloads: list[bytes], damage: str, record: int,
                                        message: str, survivors: list[int]) -> None:
    from kemp_data.shards.reader import read_all

    records = [encode_record(p) for p in scenario_payloads]
    offset = sum(len(r) for r in records[:record])
    data = bytearray(b"".join(records))
    at = {"payload": offset + 12 + len(scenario_payloads[record]) // 2, "header": offset + 3,
          "footer": offset + len(records[record]) - 2}
    if damage == "truncate":
        del data[offset + 100 :]
    else:
        data[at[damage]] ^= 0x10
    bad = tmp_path / "damaged.tfrecord"
    bad.write_bytes(bytes(data))

    result = _run_cli(bad, "--out", tmp_path / "out")
    assert result.exit_code == 1 and result.stdout == ""
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert re.fullmatch(rf"error: {re.escape(str(bad))}: {message.format(offset=offset)}\n", result.stderr)
    assert not (tmp_path / "out").exists()

    # A previous output folder is left as it was by a failed --overwrite.
    good = tmp_path / "good.tfrecord"
    good.write_bytes(b"".join(records))
    assert _run_cli(good, "--out", tmp_path / "prev").exit_code == 0
    before = _folder_bytes(tmp_path / "prev")
    assert _run_cli(bad, "--out", tmp_path / "prev", "--overwrite").exit_code == 1
    assert _folder_bytes(tmp_path / "prev") == before

    # With --skip-corrupt the shards hold exactly the samples of the intact records.
    assert _run_cli(bad, "--out", tmp_path / "skipped", "--skip-corrupt").exit_code == 0
    intact = tmp_path / "intact.tfrecord"
    intact.write_bytes(b"".join(records[k] for k in survivors))
    assert _run_cli(intact, "--out", tmp_path / "reference").exit_code == 0
    got, want = read_all(tmp_path / "skipped"), read_all(tmp_path / "reference")
    assert got.keys() == want.keys()
    assert len(want["track_id"]) > 0
    for name in want:
        assert np.array_equal(got[name], want[name], equal_nan=got[name].dtype.kind == "f"), name
