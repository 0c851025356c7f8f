"""The fused vectorizer kernels against plain-numpy references: bit-identical columns.

`vectorize_scene` describes the map's segments instead of copying them (`segment_table`), prunes the nearest
segment search with bounding boxes (`nearest_segments`), and writes every column once in its final dtype
(`gather_segments`, `agent_states`). Each is checked here against the plain path it replaces
(tests/_support/vectorize_reference_samples.py, `MapSegments`, `segment_distances`, stable sorts), byte for byte.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kemp_data.scene import POLYGON_KINDS
from kemp_data.vectorize import _kernels
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.vectorize.sample import vectorize_scene, wrap_angle
from kemp_data.womd.adapter import decode_scenario
from kemp_data.womd.synthetic import make_scenario

from _support.map_segments import Features, kernel_segments
from _support.vectorize_configs import CONFIGS, assert_same_columns
from _support.vectorize_reference_samples import vectorize_scene_reference


def test_zero_caps_give_empty_columns(womd_case) -> None:
    """Caps of 0 (allowed by the config; the plain path could not take them): empty, well-shaped columns."""
    from kemp_data.shards.schema import columns

    config = VectorizeConfig(num_future=0, max_neighbors=0, max_polylines=0, max_signals=0)
    got = vectorize_scene(womd_case.scene, config)[0]
    k = len(got["track_id"])
    for name, (dtype, shape) in columns(config).items():
        assert got[name].shape == (k, *shape), name
        assert got[name].dtype == dtype or got[name].dtype.kind == dtype.kind == "U", name


@pytest.mark.parametrize("config_name", list(CONFIGS))
def test_vectorize_scene_equals_the_reference(womd_case, config_name: str) -> None:
    config = CONFIGS[config_name]
    got, skipped = vectorize_scene(womd_case.scene, config)
    want, want_skipped = vectorize_scene_reference(womd_case.scene, config)
    assert skipped == want_skipped
    assert_same_columns(got, want)


@pytest.mark.parametrize("seed", [3, 11])
@pytest.mark.parametrize("config_name", ["womd-default", "long-windows-small-caps", "one-of-each"])
def test_vectorize_synthetic_scene_equals_the_reference(seed: int, config_name: str) -> None:
    scene = decode_scenario(make_scenario(seed, num_tracks=30, num_map_points=3_000).SerializeToString())
    config = CONFIGS[config_name]
    assert_same_columns(vectorize_scene(scene, config)[0], vectorize_scene_reference(scene, config)[0])


def table_as_dense(f: Features, table: tuple[np.ndarray, ...], p: int) -> tuple[np.ndarray, ...]:
    """Expand `segment_table`'s description into `split_segments`' dense (xy, valid, feature) arrays."""
    feature, first, length, prev, geometry = table
    bbox = geometry[:4].T
    xy, valid = np.zeros((len(feature), p, 2)), np.zeros((len(feature), p), np.bool_)
    for g in range(len(feature)):
        s, e = f.point_offsets[feature[g]], f.point_offsets[feature[g] + 1]
        walk = (first[g] + np.arange(length[g])) % (e - s) + s
        xy[g, : length[g]] = f.points[walk, :2]
        valid[g, : length[g]] = True
        assert (f.points[walk, 0] >= bbox[g, 0]).all() and (f.points[walk, 0] <= bbox[g, 1]).all()
        assert (f.points[walk, 1] >= bbox[g, 2]).all() and (f.points[walk, 1] <= bbox[g, 3]).all()
        assert (geometry[4:, g] == f.points[walk[0], :2]).all()
        if prev[g] >= 0:  # the run point before the first: where the first point's direction comes from
            assert s <= prev[g] < e
    return xy, valid, feature


def check_table(f: Features, break_distance: float, p: int) -> None:
    dense = kernel_segments(f, break_distance, p)
    table = _kernels.segment_table(f.point_offsets, f.points, f.closed, break_distance, p)
    xy, valid, feature = table_as_dense(f, table, p)
    np.testing.assert_array_equal(feature, dense.feature)
    np.testing.assert_array_equal(valid, dense.valid)
    np.testing.assert_array_equal(xy, dense.xy)


def check_nearest(f: Features, break_distance: float, p: int, queries: np.ndarray, m_cap: int) -> None:
    """nearest_segments == the first m_cap of a stable argsort of segment_distances, for every query."""
    dense = kernel_segments(f, break_distance, p)
    feature, first, length, prev, geometry = _kernels.segment_table(f.point_offsets, f.points, f.closed,
                                                                     break_distance, p)
    chosen = np.full((len(queries), m_cap), -7, np.int64)
    cnt = _kernels.nearest_segments(f.point_offsets, f.points, feature, first, length, geometry,
                                    np.ascontiguousarray(queries[:, 0]), np.ascontiguousarray(queries[:, 1]),
                                    m_cap, chosen)
    assert cnt == min(m_cap, len(feature))
    for k, (x, y) in enumerate(queries):
        d = _kernels.segment_distances(dense.xy, dense.valid, float(x), float(y))
        np.testing.assert_array_equal(chosen[k, :cnt], np.argsort(d, kind="stable")[:cnt])


@pytest.mark.parametrize("p, break_distance", [(20, 1.0), (7, 0.5), (2, 3.0)])
def test_segment_table_and_nearest_on_scenes(womd_case, p: int, break_distance: float) -> None:
    f = Features.of_scene(womd_case.scene)
    check_table(f, break_distance, p)
    rng = np.random.default_rng(p)
    lo, hi = f.points[:, :2].min(axis=0), f.points[:, :2].max(axis=0)
    queries = np.concatenate([rng.uniform(lo - 50, hi + 50, (6, 2)), f.points[:3, :2]])  # on points: ties at 0
    for m_cap in (1, 17, 256, 100_000):
        check_nearest(f, break_distance, p, queries, m_cap)


coords = st.integers(-6, 6).map(lambda v: v * 0.5)  # a coarse grid: equal distances and zero-length steps happen
polyline = st.lists(st.tuples(coords, coords), min_size=0, max_size=9)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(polyline, st.booleans()), min_size=0, max_size=6), st.integers(2, 5),
       st.sampled_from([0.5, 1.0, 4.0]), st.lists(st.tuples(coords, coords), min_size=1, max_size=3),
       st.integers(1, 12))
def test_segment_table_and_nearest_on_random_features(features, p: int, break_distance: float, queries,
                                                      m_cap: int) -> None:
    f = Features.from_lists([np.array(x, np.float64).reshape(-1, 2) for x, _ in features], [c for _, c in features])
    check_table(f, break_distance, p)
    check_nearest(f, break_distance, p, np.array(queries, np.float64), m_cap)


def test_far_away_map_is_pruned_safely() -> None:
    """City-scale coordinates (1e5 m and more): the box margin stays far above rounding."""
    rng = np.random.default_rng(5)
    lines = [np.cumsum(rng.normal(0, 0.4, (30, 2)), axis=0) + rng.uniform(-3e5, 3e5, 2) for _ in range(40)]
    f = Features.from_lists(lines, [False] * 20 + [True] * 20)
    queries = np.concatenate([line[::7] + rng.normal(0, 2, (5, 2)) for line in lines[:6]])
    check_table(f, 1.0, 20)
    check_nearest(f, 1.0, 20, queries, 9)


def test_wrap_angle_kernel_is_numpys_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate([
        rng.uniform(-20, 20, 20_000), rng.uniform(-3.5 * np.pi, 3.5 * np.pi, 20_000),
        np.array([0.0, -0.0, np.pi, -np.pi, 2 * np.pi, -2 * np.pi, 3 * np.pi, -3 * np.pi, 1e-300, -1e-300,
                  np.nextafter(np.pi, 0), np.nextafter(-np.pi, 0), np.nextafter(3 * np.pi, 0), 1e9, -1e9]),
    ])
    got = np.array([_kernels.wrap_angle(v) for v in x])
    assert got.tobytes() == wrap_angle(x).tobytes()


def test_nearest_rows_is_a_stable_sort() -> None:
    rng = np.random.default_rng(1)
    d = rng.integers(0, 5, (6, 40)).astype(np.float64)  # many ties
    d[:, ::7] = np.inf
    values = np.arange(100, 140)
    for k_cap in (0, 1, 10, 40, 50):
        out = np.empty((6, k_cap), np.int64)
        cnt = _kernels.nearest_rows(d, k_cap, values, -1, out)
        assert cnt == min(k_cap, 40)
        for r in range(6):
            order = np.argsort(d[r], kind="stable")[:cnt]
            want = np.full(k_cap, -1)
            want[:cnt] = np.where(d[r, order] < np.inf, values[order], -1)
            np.testing.assert_array_equal(out[r], want)


def test_polygon_kinds_constant() -> None:
    from kemp_data.vectorize.sample import _POLYGON_CODES

    assert sorted(_POLYGON_CODES.tolist()) == sorted(int(k) for k in POLYGON_KINDS)


@pytest.mark.parametrize("config_name", ["womd-default", "one-of-each"])
def test_scene_without_map_or_signals_equals_the_reference(config_name: str) -> None:
    """No map features and no traffic lights: every map and signal row is padding."""
    import dataclasses

    from kemp_data.scene import MapFeatures, TrafficSignals

    full = decode_scenario(make_scenario(7, num_tracks=12, num_map_points=500).SerializeToString())
    scene = dataclasses.replace(full, map=MapFeatures.empty(), signals=TrafficSignals.empty())
    config = CONFIGS[config_name]
    got = vectorize_scene(scene, config)[0]
    assert_same_columns(got, vectorize_scene_reference(scene, config)[0])
    assert not got["map_valid"].any() and (got["tl_lane_id"] == -1).all()
