"""AV2 map JSON parsing on project-written maps: centerline vs boundary midpoint, mark types, dedup, polygons,
densification, and bad maps refused naming the file."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kemp_data.av2.map_json import (
    BOUNDARY_ID_OFFSET,
    MARK_TYPE_MAP,
    Av2MapError,
    find_map_json,
    lane_segment_dict,
    midpoint_centerline,
    read_map_json,
    write_map_json,
)
from kemp_data.polylines import densify, resample_arc
from kemp_data.scene import MapKind, PolylineType

# AV2's LaneMarkType values (spec §3.3)
LANE_MARK_TYPES = ["DASH_SOLID_YELLOW", "DASH_SOLID_WHITE", "DASHED_WHITE", "DASHED_YELLOW", "DOUBLE_SOLID_YELLOW",
                   "DOUBLE_SOLID_WHITE", "DOUBLE_DASH_YELLOW", "DOUBLE_DASH_WHITE", "SOLID_YELLOW", "SOLID_WHITE",
                   "SOLID_DASH_WHITE", "SOLID_DASH_YELLOW", "SOLID_BLUE", "NONE", "UNKNOWN"]
LEFT = np.array([[0.0, 3.8, 1.0], [10.0, 3.8, 1.0], [20.0, 3.8, 1.0]])
RIGHT = np.array([[0.0, 0.0, 1.0], [20.0, 0.0, 1.0]])


def lane(i: int, **kw) -> dict:
    args = {"left": LEFT + [0, 10 * i, 0], "right": RIGHT + [0, 10 * i, 0]}
    args.update(kw)
    return lane_segment_dict(i, args.pop("left"), args.pop("right"), **args)


def test_every_lane_mark_type_has_a_mapping() -> None:
    assert sorted(MARK_TYPE_MAP) == sorted(LANE_MARK_TYPES)
    assert MARK_TYPE_MAP["NONE"] is None
    assert MARK_TYPE_MAP["SOLID_WHITE"] == PolylineType.ROAD_LINE_SOLID_SINGLE_WHITE
    assert MARK_TYPE_MAP["DOUBLE_SOLID_YELLOW"] == PolylineType.ROAD_LINE_SOLID_DOUBLE_YELLOW
    assert MARK_TYPE_MAP["DASH_SOLID_YELLOW"] == PolylineType.ROAD_LINE_PASSING_DOUBLE_YELLOW


def test_json_centerline_is_used_when_present_else_the_boundary_midpoint(tmp_path: Path) -> None:
    center = np.array([[0.0, 1.9, 0.0], [7.0, 2.0, 0.0], [20.0, 1.9, 0.0]])
    path = write_map_json(tmp_path / "m.json", [lane(1, centerline=center), lane(2)])
    mf = read_map_json(path, spacing_m=None)
    np.testing.assert_array_equal(mf.feature_points(0), center)
    # lane 2 has no centerline: its boundaries (3 and 2 points) are resampled to 10 points each and averaged
    want = 0.5 * (resample_arc(LEFT + [0, 20, 0], 10) + resample_arc(RIGHT + [0, 20, 0], 10))
    np.testing.assert_allclose(mf.feature_points(1), want)
    np.testing.assert_allclose(mf.feature_points(1)[:, 1], 21.9)
    np.testing.assert_allclose(mf.feature_points(1)[:, 0], np.linspace(0, 20, 10))
    # asked to ignore the JSON centerline, lane 1 gets the midpoint too
    mid = read_map_json(path, spacing_m=None, use_json_centerline=False).feature_points(0)
    np.testing.assert_allclose(mid, midpoint_centerline(LEFT + [0, 10, 0], RIGHT + [0, 10, 0]))


def test_midpoint_matches_the_json_centerline_on_the_real_map(real_av2_dir: Path) -> None:
    path = find_map_json(real_av2_dir, real_av2_dir.name)
    with_json = read_map_json(path, spacing_m=None)
    midpoint = read_map_json(path, spacing_m=None, use_json_centerline=False)
    lanes = np.flatnonzero(with_json.kind == int(MapKind.LANE))
    worst = max(float(np.abs(resample_arc(with_json.feature_points(i), 10) - midpoint.feature_points(i))[:, :2].max())
                for i in lanes)
    assert worst < 0.25  # measured 0.17 m


def test_mismatched_boundary_lengths() -> None:
    left = np.array([[0.0, 2.0, 0], [1.0, 2.0, 0], [2.0, 2.0, 0], [9.0, 2.0, 0], [10.0, 2.0, 0]])
    right = np.array([[0.0, 0.0, 0], [10.0, 0.0, 0]])
    mid = midpoint_centerline(left, right)
    np.testing.assert_allclose(mid, np.stack([np.linspace(0, 10, 10), np.ones(10), np.zeros(10)], 1))


def test_boundaries_become_road_lines_once(tmp_path: Path) -> None:
    shared = np.array([[0.0, 3.8, 0.0], [20.0, 3.8, 0.0]])
    lanes = [
        lane_segment_dict(10, shared, np.array([[0.0, 0, 0], [20.0, 0, 0]]), left_mark="DASHED_WHITE",
                          right_mark="SOLID_WHITE", left_neighbor_id=11),
        # lane 11 lies left of lane 10 and runs the other way: its right boundary is lane 10's left one, reversed
        lane_segment_dict(11, np.array([[20.0, 7.6, 0], [0.0, 7.6, 0]]), shared[::-1], left_mark="NONE",
                          right_mark="DASHED_WHITE", right_neighbor_id=10),
    ]
    mf = read_map_json(write_map_json(tmp_path / "m.json", lanes), spacing_m=None)
    lines = np.flatnonzero(mf.kind == int(MapKind.ROAD_LINE))
    assert mf.ids[lines].tolist() == [BOUNDARY_ID_OFFSET + 20, BOUNDARY_ID_OFFSET + 21]  # lane 10 left, right
    assert mf.polyline_type[lines].tolist() == [int(PolylineType.ROAD_LINE_BROKEN_SINGLE_WHITE),
                                                int(PolylineType.ROAD_LINE_SOLID_SINGLE_WHITE)]
    assert [int(m) for m in mf.lane_flags] == [0] * mf.num_features


def test_polygons_and_feature_order(tmp_path: Path) -> None:
    ring = np.array([[0.0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0], [0, 0, 0]])  # closed as in the files
    e1 = np.array([[1.0, 1, 0], [1.0, 5, 0]])
    e2 = np.array([[3.0, 1, 0], [3.0, 5, 0]])
    path = write_map_json(tmp_path / "m.json", [lane(5), lane(3)], [(9, ring), (2, ring + 20)],
                          [(8, e1, e2), (4, e1 + 30, e2 + 30)])
    mf = read_map_json(path, spacing_m=None)
    assert mf.ids.tolist() == [3, 5, 4, 8, 2, 9]  # lanes, (no painted lines), crossings, areas; each by id
    assert mf.kind.tolist() == [1, 1, 5, 5, 8, 8]
    np.testing.assert_array_equal(mf.feature_points(3), [[1, 1, 0], [1, 5, 0], [3, 5, 0], [3, 1, 0]])
    np.testing.assert_array_equal(mf.feature_points(5), ring[:4])  # the repeated closing vertex dropped
    assert mf.polyline_type.tolist()[2:] == [int(PolylineType.CROSSWALK)] * 2 + [int(PolylineType.DRIVABLE_AREA)] * 2
    assert mf.entry_lanes[0].tolist() == [] and mf.speed_limit_mph.shape == (6,)


def test_pedestrian_crossings_are_optional(tmp_path: Path) -> None:
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"lane_segments": {"1": lane(1)}, "drivable_areas": {}}))
    assert read_map_json(path).num_features == 1


def _map_text(**edits) -> str:
    d = json.loads(json.dumps({"drivable_areas": {}, "lane_segments": {"7": lane(7)}, "pedestrian_crossings": {}}))
    for path, value in edits.items():
        node = d
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[k]
        if value is KeyError:
            del node[keys[-1]]
        else:
            node[keys[-1]] = value
    return json.dumps(d)


BAD = [
    ("not_json", lambda: "{not json", "not valid JSON"),
    ("not_an_object", lambda: "[]", "top level is not an object"),
    ("no_lanes", lambda: json.dumps({"drivable_areas": {}}), "missing 'lane_segments'"),
    ("lane_key_missing", lambda: _map_text(lane_segments__7__successors=KeyError),
     r"lane segment 7: missing key\(s\) successors"),
    ("bad_lane_type", lambda: _map_text(lane_segments__7__lane_type="TRAM"), "lane_type 'TRAM'"),
    ("bad_mark", lambda: _map_text(lane_segments__7__left_lane_mark_type="ZIGZAG"),
     "left_lane_mark_type 'ZIGZAG' is not an AV2 LaneMarkType"),
    ("point_without_y", lambda: _map_text(lane_segments__7__left_lane_boundary=[{"x": 1.0}, {"x": 2.0, "y": 1.0}]),
     "left_lane_boundary point 0 has y = None, not a number"),
    ("text_coordinate", lambda: _map_text(lane_segments__7__right_lane_boundary=[{"x": "a", "y": 0}, {"x": 1, "y": 0}]),
     "right_lane_boundary point 0 has x = 'a'"),
    ("one_point", lambda: _map_text(lane_segments__7__right_lane_boundary=[{"x": 1, "y": 0}]),
     "right_lane_boundary must be a list of at least 2 points"),
    ("bad_flag", lambda: _map_text(lane_segments__7__is_intersection="yes"), "is_intersection 'yes' is not a boolean"),
    ("bad_successors", lambda: _map_text(lane_segments__7__successors=5), "successors must be a list of integers"),
    ("bad_id", lambda: _map_text(lane_segments__7__id="7"), "id '7' is not an integer"),
    ("crossing_without_edge", lambda: _map_text(pedestrian_crossings={"3": {"id": 3, "edge1": []}}),
     "pedestrian crossing 3: needs id, edge1 and edge2"),
    ("area_too_small", lambda: _map_text(drivable_areas={"4": {"id": 4, "area_boundary": [{"x": 0, "y": 0}]}}),
     "drivable area 4: area_boundary must be a list of at least 3 points"),
]


@pytest.mark.parametrize(("make", "message"), [(m, e) for _, m, e in BAD], ids=[n for n, _, _ in BAD])
def test_bad_maps_are_refused_naming_the_file(tmp_path: Path, make, message: str) -> None:
    path = tmp_path / "log_map_archive_x.json"
    path.write_text(make())
    with pytest.raises(Av2MapError, match=rf"^{re.escape(str(path))}: .*{message}") as info:
        read_map_json(path)
    assert "\n" not in str(info.value)


def test_find_map_json(tmp_path: Path) -> None:
    with pytest.raises(Av2MapError, match=rf"^{re.escape(str(tmp_path))}: no map JSON .*log_map_archive_abc.json"):
        find_map_json(tmp_path, "abc")
    write_map_json(tmp_path / "log_map_archive_other.json", [])
    assert find_map_json(tmp_path, "abc").name == "log_map_archive_other.json"  # the folder's only map
    write_map_json(tmp_path / "log_map_archive_abc.json", [])
    assert find_map_json(tmp_path, "abc").name == "log_map_archive_abc.json"


# ---- densify / resample ----

def test_densify_keeps_vertices_and_bounds_the_spacing() -> None:
    pts = np.array([[0.0, 0, 0], [1.2, 0, 0], [1.2, 0, 0], [1.2, 0.3, 0], [5.0, 5.0, 0.0],  # open, with a repeat
                    [0.0, 0, 0], [2.0, 0, 0], [2.0, 2.0, 0]])  # a closed triangle
    off = np.array([0, 5, 5, 8])  # an empty feature in between
    out, noff = densify(pts, off, 0.5, np.array([False, True, True]))
    assert noff[0] == 0 and noff[1] == noff[2]
    first = out[noff[0]: noff[1]]
    np.testing.assert_array_equal(first[[0, -1]], pts[[0, 4]])
    for v in pts[:5]:
        assert np.any(np.all(first == v, axis=1))
    assert np.linalg.norm(np.diff(first, axis=0), axis=1).max() <= 0.5 + 1e-12
    tri = out[noff[2]: noff[3]]
    closed = np.vstack([tri, tri[:1]])
    assert np.linalg.norm(np.diff(closed, axis=0), axis=1).max() <= 0.5 + 1e-12  # closing edge densified too
    assert not np.array_equal(tri[-1], tri[0])  # still implicitly closed
    assert len(tri) == 4 + 4 + 6  # 2 m, 2 m, 2.83 m edges: ceil(L / 0.5) points each


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.1, 0.5, 2.0]))
def test_densify_random(seed: int, spacing: float) -> None:
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 8, rng.integers(1, 6))
    off = np.r_[0, np.cumsum(counts)]
    pts = rng.normal(0, 3, (int(off[-1]), 3))
    closed = rng.random(len(counts)) < 0.5
    out, noff = densify(pts, off, spacing, closed)
    for i in range(len(counts)):
        seg, orig = out[noff[i]: noff[i + 1]], pts[off[i]: off[i + 1]]
        assert len(seg) >= len(orig) and (len(orig) == 0 or np.array_equal(seg[0], orig[0]))
        if len(seg) > 1:
            ring = np.vstack([seg, seg[:1]]) if closed[i] else seg
            assert np.linalg.norm(np.diff(ring, axis=0), axis=1).max() <= spacing * (1 + 1e-9)
        # the original vertices appear in order
        j = 0
        for p in seg:
            if j < len(orig) and np.array_equal(p, orig[j]):
                j += 1
        assert j == len(orig)


def test_resample_arc() -> None:
    pts = np.array([[0.0, 0], [3.0, 0], [3.0, 4.0]])
    out = resample_arc(pts, 8)
    np.testing.assert_allclose(out[[0, -1]], pts[[0, -1]])
    seg = np.linalg.norm(np.diff(out, axis=0), axis=1)
    np.testing.assert_allclose(seg[[0, 1, 3, 4, 6]], 1.0)  # arc length 7 in 7 equal steps (not cutting corners)
    np.testing.assert_allclose(resample_arc(np.array([[2.0, 2.0]]), 3), [[2, 2]] * 3)
    with pytest.raises(ValueError):
        resample_arc(pts, 1)
