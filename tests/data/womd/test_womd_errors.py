"""Inputs the WOMD adapter must refuse, each with a message naming the file and record."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from kemp_data.io.tfrecord import ReadStats, TFRecordError, encode_record, read_tfrecord, write_tfrecord
from kemp_data.scene import FLOAT32_MAX, SceneError
from kemp_data.womd.adapter import WomdFormatError, decode_scenario, looks_like_tf_example, read_womd_file

from _support import protowire as w

DECODERS = ["numba", "protobuf"]


@pytest.fixture(scope="module")
def good_payloads(womd_fixture_files: list[Path]) -> list[bytes]:
    return [r.payload for r in read_tfrecord(womd_fixture_files[0])]


@pytest.mark.parametrize("decoder", DECODERS)
def test_the_file_format_is_recognised(real_womd_example: Path, real_womd: Path, decoder: str) -> None:
    # The tf.Example release is recognised (and converted: tests/data/womd/test_tf_example.py), whatever decoder
    # the Scenario records would use.
    for path, fmt in ((real_womd_example, "tf.Example"), (real_womd, "Scenario")):
        stats = ReadStats()
        assert len(list(read_womd_file(path, decoder=decoder, stats=stats))) == 1  # type: ignore[arg-type]
        assert stats.payload_format == fmt


def test_damaged_tf_example_record_names_file_record_and_format(tmp_path: Path, real_womd_example: Path) -> None:
    payload = next(read_tfrecord(real_womd_example)).payload
    path = tmp_path / "cut-example.tfrecord"
    write_tfrecord(path, [payload, payload[: len(payload) // 2]])  # framing fine, second Example cut short
    offset = len(encode_record(payload))
    with pytest.raises(WomdFormatError,
                       match=rf"^{re.escape(str(path))}: record 1 at byte {offset} is not a valid tf\.Example"):
        list(read_womd_file(path))
    stats = ReadStats()
    assert len(list(read_womd_file(path, skip_corrupt=True, stats=stats))) == 1
    assert stats.skipped == 1 and stats.payload_format == "tf.Example"


def test_tf_example_detection(real_womd_example: Path, real_womd: Path) -> None:
    assert looks_like_tf_example(next(read_tfrecord(real_womd_example)).payload)
    assert not looks_like_tf_example(next(read_tfrecord(real_womd)).payload)
    assert not looks_like_tf_example(b"")
    assert not looks_like_tf_example(w.scenario())


@pytest.mark.parametrize("decoder", DECODERS)
@pytest.mark.parametrize(
    "garbage",
    [b"\xff" * 40, b"\x0a\x7f" + b"x" * 5, w.scenario()[:-5]],
    ids=["over-long-varint", "length-past-end", "truncated-scenario"],
)
def test_garbage_record_names_file_and_record(tmp_path: Path, good_payloads: list[bytes], decoder: str,
                                              garbage: bytes) -> None:
    path = tmp_path / "mixed.tfrecord"
    write_tfrecord(path, [good_payloads[0], garbage, good_payloads[1]])
    offset = len(encode_record(good_payloads[0]))
    got = []
    with pytest.raises(WomdFormatError,
                       match=rf"^{re.escape(str(path))}: record 1 at byte {offset} is not a valid Scenario"):
        for rec in read_womd_file(path, decoder=decoder):  # type: ignore[arg-type]
            got.append(rec.scene.scenario_id)
    assert len(got) == 1

    stats = ReadStats()
    records = list(read_womd_file(path, decoder=decoder, skip_corrupt=True, stats=stats))  # type: ignore[arg-type]
    assert [r.index for r in records] == [0, 2]
    assert [r.scene.scenario_id for r in records] == [decode_scenario(p).scenario_id for p in good_payloads]
    assert stats.skipped == 1
    assert stats.records == 3  # framing was fine: three records read, one of them not a Scenario


def test_framing_error_passes_through(tmp_path: Path, good_payloads: list[bytes]) -> None:
    path = tmp_path / "cut.tfrecord"
    path.write_bytes(encode_record(good_payloads[0]) + encode_record(good_payloads[1])[:100])
    with pytest.raises(TFRecordError, match=rf"{re.escape(str(path))}: truncated record at byte \d+"):
        list(read_womd_file(path))
    stats = ReadStats()
    assert len(list(read_womd_file(path, skip_corrupt=True, stats=stats))) == 1
    assert stats.skipped == 1


@pytest.mark.parametrize("decoder", DECODERS)
def test_tracks_with_different_state_counts(tmp_path: Path, decoder: str) -> None:
    payload = w.scenario(tracks=[w.track(7, 1, 3), w.track(8, 1, 2)])
    with pytest.raises(SceneError, match=r"scenario 'hand-built': track id 8 has 2 states, expected 3"):
        decode_scenario(payload, decoder)  # type: ignore[arg-type]
    # Without timestamps the first track sets the count.
    with pytest.raises(SceneError, match="track id 8 has 2 states, expected 3"):
        decode_scenario(w.scenario(timestamps=b"", tracks=[w.track(7, 1, 3), w.track(8, 1, 2)]), decoder)  # type: ignore[arg-type]
    # Through the file reader it is a WomdFormatError naming the file and record.
    path = tmp_path / "ragged.tfrecord"
    write_tfrecord(path, [payload])
    with pytest.raises(WomdFormatError, match=rf"{re.escape(str(path))}: record 0 at byte 0 .*track id 8 has 2"):
        list(read_womd_file(path, decoder=decoder))  # type: ignore[arg-type]


@pytest.mark.parametrize("decoder", DECODERS)
@pytest.mark.parametrize(
    ("state", "pattern"),
    [
        (w.object_state(float("nan"), 1.0), "track id 7 has a non-finite position at valid step 1"),
        (w.object_state(1.0, float("inf")), "track id 7 has a non-finite position at valid step 1"),
        (w.object_state(1.0, 1.0, heading=float("nan")), "track id 7 has a non-finite heading at valid step 1"),
        # finite in the proto's double, inf in the shards' float32: refused, naming the field
        (w.object_state(1e39, 1.0), r"track id 7 has an out-of-range \(1e\+39: beyond float32's ±3\.403e\+38, the "
                                    r"shards' type\) position at valid step 1"),
        (w.object_state(1.0, -3.5e38), r"track id 7 has an out-of-range \(-3\.5e\+38: .*\) position at valid step 1"),
    ],
    ids=["nan-x", "inf-y", "nan-heading", "1e39-x", "-3.5e38-y"],
)
def test_non_finite_value_at_valid_state(decoder: str, state: bytes, pattern: str) -> None:
    states = [w.object_state(0.0, 0.0), state, w.object_state(2.0, 0.0)]
    payload = w.scenario(tracks=[w.track(7, 1, states=states), w.track(8, 1, 3)])
    with pytest.raises(SceneError, match=pattern):
        decode_scenario(payload, decoder)  # type: ignore[arg-type]


@pytest.mark.parametrize("decoder", DECODERS)
def test_non_finite_value_at_invalid_state_is_accepted(decoder: str) -> None:
    bad = w.object_state(float("nan"), 1.0)[:-1] + b"\x00"  # same fields, valid = false
    states = [w.object_state(0.0, 0.0), bad, w.object_state(2.0, 0.0)]
    scene = decode_scenario(w.scenario(tracks=[w.track(7, 1, states=states), w.track(8, 1, 3)]), decoder)  # type: ignore[arg-type]
    assert scene.tracks.valid[0].tolist() == [True, False, True]


@pytest.mark.parametrize("decoder", DECODERS)
def test_map_point_beyond_float32_names_the_file_record_and_feature(decoder: str, tmp_path: Path) -> None:
    payload = w.scenario(features=[w.map_feature(41, (w.LANE, w.lane([(0, 0), (2e39, 0)])))])
    path = tmp_path / "far.tfrecord"
    write_tfrecord(path, [payload])
    with pytest.raises(WomdFormatError, match=rf"{re.escape(str(path))}: record 0 at byte 0 .*map feature id 41 has "
                                              r"an out-of-range \(2e\+39"):
        list(read_womd_file(path, decoder=decoder))  # type: ignore[arg-type]
    # the largest float32 itself still fits
    edge = w.scenario(features=[w.map_feature(41, (w.LANE, w.lane([(0, 0), (FLOAT32_MAX, 0)])))])
    assert decode_scenario(edge, decoder).map.points[1, 0] == FLOAT32_MAX  # type: ignore[arg-type]


@pytest.mark.parametrize("decoder", DECODERS)
def test_non_finite_map_point(decoder: str) -> None:
    payload = w.scenario(features=[w.map_feature(41, (w.LANE, w.lane([(0, 0), (float("nan"), 0)])))])
    with pytest.raises(SceneError, match="map feature id 41 has a non-finite point"):
        decode_scenario(payload, decoder)  # type: ignore[arg-type]
