"""Map segment splitting: the numba kernel against the plain-numpy reference, and its invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kemp_data.scene import POLYGON_KINDS
from kemp_data.vectorize.sample import MapSegments

from _support.map_segments import Features, kernel_segments
from _support.vectorize_reference import Segments, feature_walk, split_segments_reference


def assert_matches_reference(f: Features, break_distance: float, p: int) -> Segments:
    got = kernel_segments(f, break_distance, p)
    ref = split_segments_reference(f.point_offsets, f.points, f.closed, break_distance, p)
    assert got.xy.shape == ref.xy.shape
    np.testing.assert_array_equal(got.feature, ref.feature)
    np.testing.assert_array_equal(got.valid, ref.valid)
    np.testing.assert_array_equal(got.xy, ref.xy)  # points are copied, never computed: exact
    np.testing.assert_allclose(got.direction, ref.direction, rtol=0, atol=1e-12)
    check_invariants(got, f, break_distance, p)
    return ref


def check_invariants(seg: Segments, f: Features, break_distance: float, p: int) -> None:
    counts = seg.valid.sum(axis=1)
    assert ((counts >= 1) & (counts <= p)).all(), "a segment is empty or has more than P points"
    np.testing.assert_array_equal(seg.valid, np.arange(p)[None, :] < counts[:, None], "valid points not a prefix")
    assert (seg.xy[~seg.valid] == 0).all() and (seg.direction[~seg.valid] == 0).all(), "padding is not zero"
    assert (np.diff(seg.feature) >= 0).all(), "segments not in feature order"

    for s in range(len(seg.xy)):
        pts = seg.xy[s, : counts[s]]
        steps = np.diff(pts, axis=0)
        if not f.closed[seg.feature[s]]:  # polygons are never broken at gaps
            assert ((steps**2).sum(axis=1) <= break_distance**2).all(), f"segment {s} spans a gap"
        own = f.points[f.point_offsets[seg.feature[s]] : f.point_offsets[seg.feature[s] + 1], :2]
        assert all((own == q).all(axis=1).any() for q in pts), f"segment {s} has a point not of its feature"
        norm = np.hypot(*seg.direction[s, : counts[s]].T)
        assert (np.isclose(norm, 1.0, atol=1e-9) | (norm == 0)).all(), f"segment {s}: direction not unit"
        if counts[s] == 1:  # a chunk continuing a run has >= 2 points, so this is a one-point run
            assert norm[0] == 0, f"segment {s}: a lone point has a direction"
        # Along a segment each direction points from the previous point to this one.
        moving = (steps**2).sum(axis=1) > 0
        unit = steps[moving] / np.hypot(*steps[moving].T)[:, None]
        np.testing.assert_allclose(seg.direction[s, 1 : counts[s]][moving], unit, atol=1e-9)

    # Feature by feature: chunks either share their boundary point (same run) or are a gap apart (new run),
    # and gluing them back together (one copy of each shared point) gives back every point of the feature.
    for fi in range(len(f.point_offsets) - 1):
        idx = np.flatnonzero(seg.feature == fi)
        walk = feature_walk(f.points[f.point_offsets[fi] : f.point_offsets[fi + 1], :2], bool(f.closed[fi]))
        if len(walk) == 0:
            assert len(idx) == 0
            continue
        glued = [seg.xy[idx[0], : counts[idx[0]]]]
        for a, b in zip(idx[:-1], idx[1:], strict=True):
            last, first = seg.xy[a, counts[a] - 1], seg.xy[b, 0]
            if ((first - last) ** 2).sum() > break_distance**2 and not f.closed[fi]:
                glued.append(seg.xy[b, : counts[b]])  # a new run
            else:
                assert (first == last).all(), f"segments {a}, {b} of one run do not share their boundary point"
                assert counts[a] == p, f"segment {a} was cut before it was full"
                glued.append(seg.xy[b, 1 : counts[b]])
        np.testing.assert_array_equal(np.concatenate(glued), walk)


# ---------------------------------------------------------------------------------------------------------
# Hand-computed cases


def _line(n: int, spacing: float = 0.5, start: tuple[float, float] = (0.0, 0.0), angle: float = 0.0) -> np.ndarray:
    s = np.arange(n) * spacing
    return np.stack([start[0] + s * np.cos(angle), start[1] + s * np.sin(angle)], axis=-1)


def test_straight_line_in_chunks_sharing_boundaries() -> None:
    f = Features.from_lists([_line(45)], [False])
    seg = kernel_segments(f, 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [20, 20, 7]  # points 0-19, 19-38, 38-44
    assert seg.xy[1, 0].tolist() == seg.xy[0, 19].tolist() == [9.5, 0.0]
    assert seg.xy[2, 0].tolist() == seg.xy[1, 19].tolist() == [19.0, 0.0]
    assert seg.xy[2, 6].tolist() == [22.0, 0.0]
    np.testing.assert_array_equal(seg.direction[seg.valid], np.tile([1.0, 0.0], (47, 1)))
    assert_matches_reference(f, 1.0, 20)


def test_diagonal_direction() -> None:
    seg = kernel_segments(Features.from_lists([_line(5, 0.5, angle=np.pi / 4)], [False]), 1.0, 20)
    np.testing.assert_allclose(seg.direction[0, :5], np.full((5, 2), np.sqrt(0.5)), atol=1e-12)


def test_gap_splits_a_feature() -> None:
    pts = np.concatenate([_line(4), _line(3, start=(4.0, 0.0))])  # 1.5 m -> 4.0 m gap
    f = Features.from_lists([pts], [False])
    seg = kernel_segments(f, 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [4, 3]
    assert seg.xy[1, 0].tolist() == [4.0, 0.0]
    assert seg.feature.tolist() == [0, 0]
    assert_matches_reference(f, 1.0, 20)


def test_step_of_exactly_break_distance_does_not_split() -> None:
    seg = kernel_segments(Features.from_lists([_line(3, spacing=1.0)], [False]), 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [3]


def test_single_point_feature() -> None:
    seg = kernel_segments(Features.from_lists([[[3.0, 4.0]]], [False]), 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [1]
    assert seg.xy[0, 0].tolist() == [3.0, 4.0]
    assert seg.direction[0, 0].tolist() == [0.0, 0.0]


def test_small_polygon_is_closed() -> None:
    square = [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]]
    seg = kernel_segments(Features.from_lists([square], [True]), 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [5]
    assert seg.xy[0, 4].tolist() == [0.0, 0.0]  # first point appended: the closing edge is kept
    assert seg.direction[0, 4].tolist() == [0.0, -1.0]


def test_polygon_already_closed_is_not_closed_again() -> None:
    ring = [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.0]]
    seg = kernel_segments(Features.from_lists([ring], [True]), 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [4]


def test_polygon_with_long_edges_stays_one_closed_segment() -> None:
    # A 4 m x 2 m crosswalk has no edge under 1 m; polygons are not broken at gaps, so its 4 corners and the
    # appended closing point form one segment whose directions follow the edges.
    rect = [[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]]
    seg = kernel_segments(Features.from_lists([rect], [True]), 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [5]
    np.testing.assert_array_equal(seg.xy[0, :5], np.array(rect + [rect[0]]))
    np.testing.assert_allclose(seg.direction[0, :5], [[1, 0], [1, 0], [0, 1], [-1, 0], [0, -1]])


def test_polyline_with_the_same_points_is_broken_at_gaps() -> None:
    pts = [[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]]
    seg = kernel_segments(Features.from_lists([pts], [False]), 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [1, 1, 1, 1]


def test_two_point_polygon_is_not_closed() -> None:
    seg = kernel_segments(Features.from_lists([[[0.0, 0.0], [0.5, 0.0]]], [True]), 1.0, 20)
    assert seg.valid.sum(axis=1).tolist() == [2]


def test_empty_features_are_skipped() -> None:
    f = Features.from_lists([np.zeros((0, 2)), _line(2), np.zeros((0, 2))], [False, False, True])
    seg = kernel_segments(f, 1.0, 20)
    assert seg.feature.tolist() == [1]
    assert_matches_reference(f, 1.0, 20)


def test_duplicate_points_get_zero_direction() -> None:
    f = Features.from_lists([[[0.0, 0.0], [0.5, 0.0], [0.5, 0.0], [1.0, 0.0]]], [False])
    seg = kernel_segments(f, 1.0, 20)
    assert seg.direction[0, :4].tolist() == [[1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0]]
    assert_matches_reference(f, 1.0, 20)


@pytest.mark.parametrize(("n", "p", "expected"), [(20, 20, [20]), (21, 20, [20, 2]), (39, 20, [20, 20]),
                                                  (40, 20, [20, 20, 2]), (5, 2, [2, 2, 2, 2]), (3, 3, [3])],
                         ids=["exactly-P", "P-plus-1", "2P-minus-1", "2P", "P-is-2", "short"])
def test_chunk_lengths(n: int, p: int, expected: list[int]) -> None:
    f = Features.from_lists([_line(n)], [False])
    assert kernel_segments(f, 1.0, p).valid.sum(axis=1).tolist() == expected
    assert_matches_reference(f, 1.0, p)


# ---------------------------------------------------------------------------------------------------------
# Real and fixture maps


@pytest.mark.parametrize(("p", "break_distance"), [(20, 1.0), (5, 1.0), (20, 2.0)],
                         ids=["P20-1m", "P5-1m", "P20-2m"])
def test_kernel_matches_reference_on_scenes(womd_case, p: int, break_distance: float) -> None:
    f = Features.of_scene(womd_case.scene)
    ref = assert_matches_reference(f, break_distance, p)
    assert len(ref.xy) > womd_case.scene.map.num_features / 2


def test_map_segments_from_scene_uses_the_kernel(womd_case) -> None:
    scene = womd_case.scene
    seg = MapSegments.from_scene(scene, 20, 1.0)
    ref = split_segments_reference(scene.map.point_offsets, scene.map.points,
                                   np.isin(scene.map.kind, [int(k) for k in POLYGON_KINDS]), 1.0, 20)
    np.testing.assert_array_equal(seg.xy, ref.xy)
    np.testing.assert_array_equal(seg.valid, ref.valid)
    np.testing.assert_array_equal(seg.feature_index, ref.feature)
    assert seg.xy.dtype == np.float64 and seg.feature_index.dtype == np.int64


# ---------------------------------------------------------------------------------------------------------
# Random features


@st.composite
def random_features(draw: st.DrawFn) -> Features:
    polylines, closed = [], []
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["polyline", "polygon", "point", "empty"]))
        n = {"point": 1, "empty": 0}[kind] if kind in ("point", "empty") else draw(st.integers(2, 45))
        start = draw(st.tuples(st.floats(-500, 500), st.floats(-500, 500)))
        pts = [start]
        for _ in range(n - 1):
            step = draw(st.sampled_from(["short", "short", "short", "zero", "gap"]))
            length = {"short": draw(st.floats(0.05, 0.99)), "zero": 0.0, "gap": draw(st.floats(1.01, 8.0))}[step]
            angle = draw(st.floats(-np.pi, np.pi))
            pts.append((pts[-1][0] + length * np.cos(angle), pts[-1][1] + length * np.sin(angle)))
        if kind == "polygon" and n >= 3 and draw(st.booleans()):
            pts[-1] = pts[0]  # already closed
        polylines.append(np.array(pts[:n], np.float64).reshape(-1, 2))
        closed.append(kind == "polygon")
    return Features.from_lists(polylines, closed)


@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(f=random_features(), p=st.integers(2, 8), break_distance=st.sampled_from([0.5, 1.0, 2.0]))
def test_kernel_matches_reference_on_random_features(f: Features, p: int, break_distance: float) -> None:
    assert_matches_reference(f, break_distance, p)
