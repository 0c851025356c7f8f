"""The tf.Example release: recognised per file and converted to the same Scene type.

Expected values are read straight from the Example's feature lists (through the generic protobuf
message, not through the converter), so the converter is checked against an independent reading.
"""

from __future__ import annotations

import numpy as np
import pytest

from kemp_data.conversion import convert_womd
from kemp_data.io.tfrecord import ReadStats, read_tfrecord, write_tfrecord
from kemp_data.scene import MapKind
from kemp_data.shards.reader import read_all, read_manifest
from kemp_data.vectorize.sample import to_world_frame
from kemp_data.womd import WomdFormatError, read_womd_file
from kemp_data.womd.proto import message_class


def _feature(ex, key):
    f = ex.features.feature[key]
    return np.array(getattr(f, f.WhichOneof("kind")).value)


@pytest.fixture(scope="module")
def example_file(real_womd_example):
    return real_womd_example


@pytest.fixture(scope="module")
def example(example_file):
    return message_class("Example").FromString(next(read_tfrecord(example_file)).payload)


def test_tf_example_file_is_recognised_and_converted(example_file, example) -> None:
    stats = ReadStats()
    recs = list(read_womd_file(example_file, stats=stats))
    assert stats.payload_format == "tf.Example"
    assert len(recs) == 1
    scene = recs[0].scene
    assert scene.scenario_id == _feature(example, "scenario/id")[0].decode()
    ids = _feature(example, "state/id").astype(np.int64)
    ttp = np.flatnonzero(_feature(example, "state/tracks_to_predict") > 0)
    assert list(scene.tracks.ids[scene.tracks_to_predict]) == list(ids[ttp])
    sdc = np.flatnonzero(_feature(example, "state/is_sdc") > 0)
    assert scene.tracks.ids[scene.sdc_index] == ids[sdc[0]]
    assert scene.tracks.num_steps == 91 and scene.current_index == 10


def test_tf_example_states_match_the_features(example_file, example) -> None:
    scene = next(read_womd_file(example_file)).scene
    ids = _feature(example, "state/id").astype(np.int64)
    n = len(ids)
    x = np.concatenate([_feature(example, f"state/{p}/x").reshape(n, -1) for p in ("past", "current", "future")], 1)
    valid = np.concatenate([_feature(example, f"state/{p}/valid").reshape(n, -1) for p in
                            ("past", "current", "future")], 1) > 0
    for a, track_id in enumerate(scene.tracks.ids):
        slot = int(np.flatnonzero(ids == track_id)[0])
        np.testing.assert_array_equal(scene.tracks.valid[a], valid[slot])
        np.testing.assert_allclose(scene.tracks.position[a, valid[slot], 0], x[slot, valid[slot]], atol=1e-4)


def test_tf_example_roadgraph_becomes_map_features(example_file, example) -> None:
    scene = next(read_womd_file(example_file)).scene
    rvalid = _feature(example, "roadgraph_samples/valid") > 0
    rtype = _feature(example, "roadgraph_samples/type")
    known = rvalid & np.isin(rtype, [1, 2, 3, *range(6, 14), 15, 16, 17, 18, 19, 20])
    assert len(scene.map.points) == int(known.sum())
    lanes = scene.map.kind == MapKind.LANE
    assert lanes.sum() > 0
    assert np.isin(scene.map.polyline_type[lanes], [1, 2, 3]).all()
    # every feature is one run of a single roadgraph id
    rid = _feature(example, "roadgraph_samples/id")[known]
    for i in range(scene.map.num_features):
        s, e = scene.map.point_offsets[i], scene.map.point_offsets[i + 1]
        assert (rid[s:e] == scene.map.ids[i]).all()


def test_tf_example_converts_to_shards_with_world_round_trip(example_file, example, tmp_path) -> None:
    summary = convert_womd([example_file], tmp_path / "out")
    assert "tf.Example" in summary.describe()
    assert read_manifest(tmp_path / "out")["sources"][0]["format"] == "tf.Example"
    d = read_all(tmp_path / "out")
    ids = _feature(example, "state/id").astype(np.int64)
    n = len(ids)
    fx = _feature(example, "state/future/x").reshape(n, 80)
    fy = _feature(example, "state/future/y").reshape(n, 80)
    fv = _feature(example, "state/future/valid").reshape(n, 80) > 0
    assert len(d["track_id"]) == int((_feature(example, "state/tracks_to_predict") > 0).sum())
    for i, tid in enumerate(d["track_id"]):
        slot = int(np.flatnonzero(ids == tid)[0])
        np.testing.assert_array_equal(d["fut_valid"][i], fv[slot])
        world = to_world_frame(d["fut_xy"][i], np.array([d["origin_x"][i], d["origin_y"][i]]), d["origin_heading"][i])
        np.testing.assert_allclose(world[fv[slot]], np.stack([fx[slot], fy[slot]], -1)[fv[slot]], atol=1e-3)


def test_a_file_mixing_the_two_formats_is_an_error(example_file, real_womd, tmp_path) -> None:
    scenario = next(read_tfrecord(real_womd)).payload
    mixed = tmp_path / "mixed.tfrecord"
    write_tfrecord(mixed, [next(read_tfrecord(example_file)).payload, scenario])
    with pytest.raises(WomdFormatError, match=r"mixed\.tfrecord: record 1 is a Scenario but earlier records"):
        list(read_womd_file(mixed))


def test_a_span_of_a_file_mixing_the_two_formats_is_an_error_too(example_file, real_womd, tmp_path) -> None:
    """A reader of a later span of a file (kemp-score's workers, a conversion's --records-per-shard) learns the
    file's format from its record 0: the mix is found whichever span holds the odd record."""
    from kemp_data.io.tfrecord import file_spans

    scenario = next(read_tfrecord(real_womd)).payload
    example = next(read_tfrecord(example_file)).payload
    for name, payloads, odd in (("example-first", [example, scenario], "Scenario"),
                                ("scenario-first", [scenario, example], "tf.Example")):
        mixed = tmp_path / f"{name}.tfrecord"
        write_tfrecord(mixed, payloads)
        first, second = file_spans(mixed, pieces=2)
        assert len(list(read_womd_file(mixed, span=first))) == 1  # record 0 alone: one format
        with pytest.raises(WomdFormatError, match=rf"{name}\.tfrecord: record 1 is a {odd} but earlier records"):
            list(read_womd_file(mixed, span=second))


def test_tracks_only_decode_equals_the_full_decode_without_the_map(real_womd) -> None:
    from kemp_data.womd.adapter import decode_scenario

    payload = next(read_tfrecord(real_womd)).payload
    for decoder in ("numba", "protobuf"):
        full = decode_scenario(payload, decoder)
        lite = decode_scenario(payload, decoder, tracks_only=True)
        assert lite.map.num_features == 0 and len(lite.signals.step) == 0
        assert lite.scenario_id == full.scenario_id and lite.sdc_index == full.sdc_index
        for name in ("ids", "object_type", "position", "size", "heading", "velocity", "valid"):
            np.testing.assert_array_equal(getattr(lite.tracks, name), getattr(full.tracks, name))
        np.testing.assert_array_equal(lite.tracks_to_predict, full.tracks_to_predict)


def test_tracks_only_scenes_share_one_validated_read_only_empty_map(real_womd) -> None:
    """A tracks-only decode (kemp-score's ground truth), with either decoder, builds and checks no empty map or
    signals per scene: it shares kemp_data.scene's, read-only for good; every other decode has arrays of its
    own, writable (a read-only array is another type to numba's kernels: the vectorizer would compile again)."""
    from kemp_data.scene import NO_MAP, NO_SIGNALS
    from kemp_data.womd.adapter import decode_scenario

    payload = next(read_tfrecord(real_womd)).payload
    for decoder in ("numba", "protobuf"):
        lite = decode_scenario(payload, decoder, tracks_only=True)
        assert lite.map is NO_MAP and lite.signals is NO_SIGNALS
        full = decode_scenario(payload, decoder)
        assert full.map is not NO_MAP and full.signals is not NO_SIGNALS and full.map.num_features > 0
        assert full.map.points.flags.writeable and full.signals.step.flags.writeable
    NO_MAP.validate("the empty map")  # what Scene.validate skips for them
    NO_SIGNALS.validate("the empty signals", 1)
    with pytest.raises(ValueError, match="read-only"):
        NO_MAP.points[...] = 0
    with pytest.raises(ValueError, match="WRITEABLE"):
        NO_SIGNALS.step.flags.writeable = True
