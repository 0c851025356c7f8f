"""The map-table layout (`--map-layout table`): a scene's segments once, world frame, and each sample's rows of it.

`vectorize_scene_table` + `expand_map` must give back, byte for byte, the map columns `vectorize_scene` writes
(and every other column unchanged), for every configuration the fused kernels are tested with, on the real
scenario, the fixtures and synthetic scenes, with and without a map.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kemp_data.scene import MapFeatures, TrafficSignals
from kemp_data.vectorize.columns import PER_SAMPLE_MAP, segment_columns, stored_columns
from kemp_data.vectorize.sample import expand_map, vectorize_scene, vectorize_scene_table
from kemp_data.womd.adapter import decode_scenario
from kemp_data.womd.synthetic import make_scenario

from _support.vectorize_configs import CONFIGS, assert_same_columns


def assert_table_gives_the_samples(scene, config) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    want, want_skipped = vectorize_scene(scene, config)
    stored, segments, skipped = vectorize_scene_table(scene, config)
    assert skipped == want_skipped
    # The stored columns are the documented ones, in order, dtypes and shapes.
    spec = stored_columns(config, "table")
    assert list(stored) == list(spec)
    k = len(want["track_id"])
    for name, (dtype, shape) in spec.items():
        assert stored[name].shape == (k, *shape), name
        assert stored[name].dtype == dtype or stored[name].dtype.kind == dtype.kind == "U", name
    seg_spec = segment_columns(config)
    assert list(segments) == list(seg_spec)
    u = len(segments["segment"])
    for name, (dtype, shape) in seg_spec.items():
        assert segments[name].shape == (u, *shape), name
        assert segments[name].dtype == dtype or segments[name].dtype.kind == dtype.kind == "U", name
    # Rows are numbered 0..U-1, every row is used by some sample, padding is -1 and only at the end.
    assert (segments["segment"] == np.arange(u)).all()
    rows = stored["map_segment"]
    if k:
        assert set(np.unique(rows[rows >= 0])) == set(range(u))
        assert ((rows >= 0).sum(axis=1) == (rows >= 0).sum(axis=1)[0]).all()
    got = expand_map(rows, stored["origin_x"], stored["origin_y"], stored["origin_heading"], segments)
    merged = {name: got[name] if name in PER_SAMPLE_MAP else stored[name] for name in want}
    assert_same_columns(merged, want)
    return stored, segments


@pytest.mark.parametrize("config_name", list(CONFIGS))
def test_table_expands_to_the_per_sample_map(womd_case, config_name: str) -> None:
    assert_table_gives_the_samples(womd_case.scene, CONFIGS[config_name])


@pytest.mark.parametrize("seed", [3, 11, 19])
@pytest.mark.parametrize("config_name", ["womd-default", "all-targets", "one-of-each"])
def test_table_on_synthetic_scenes(seed: int, config_name: str) -> None:
    scene = decode_scenario(make_scenario(seed, num_tracks=30, num_map_points=3_000).SerializeToString())
    assert_table_gives_the_samples(scene, CONFIGS[config_name])


def test_table_holds_each_segment_once_across_targets(real_case) -> None:
    """With every agent a target, the samples share their segments: the table is far smaller than the copies."""
    config = CONFIGS["all-targets"]
    stored, segments = assert_table_gives_the_samples(real_case.scene, config)
    refs = int((stored["map_segment"] >= 0).sum())
    assert len(segments["segment"]) < refs / 4
    assert len(np.unique(segments["segment"])) == len(segments["segment"])


def test_scene_without_map() -> None:
    full = decode_scenario(make_scenario(7, num_tracks=12, num_map_points=500).SerializeToString())
    scene = dataclasses.replace(full, map=MapFeatures.empty(), signals=TrafficSignals.empty())
    stored, segments = assert_table_gives_the_samples(scene, CONFIGS["womd-default"])
    assert len(segments["segment"]) == 0 and (stored["map_segment"] == -1).all()


def test_scene_without_targets() -> None:
    full = decode_scenario(make_scenario(5, num_tracks=12, num_map_points=500).SerializeToString())
    scene = dataclasses.replace(full, tracks_to_predict=np.zeros(0, np.int32), predict_difficulty=np.zeros(0, np.int8))
    config = CONFIGS["womd-default"]
    stored, segments, skipped = vectorize_scene_table(scene, config)
    assert skipped == 0 and len(stored["track_id"]) == 0 and len(segments["segment"]) == 0
    assert stored["map_segment"].shape == (0, config.max_polylines)
    assert segments["xy"].shape == (0, config.points_per_polyline, 2)
