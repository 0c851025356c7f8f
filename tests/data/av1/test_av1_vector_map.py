"""The AV1 vector-map XML reader and writer (official format, spec §1.5) and the uniform-grid lane index."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kemp_data.av1 import CityMaps, read_av1_file
from kemp_data.av1.adapter import map_query_box, parse_sequence_csv, scene_from_sequence
from kemp_data.av1.synthetic import grid_city_lanes, write_city_map
from kemp_data.av1.vector_map import (
    LaneSegment,
    VectorMapError,
    find_city_map,
    read_vector_map,
    write_vector_map,
)
from kemp_data.conversion import convert_av1
from kemp_data.scene import LaneFlag, MapKind, PolylineType
from kemp_data.shards.reader import read_all, read_manifest
from kemp_data.spatial import GridIndex
from kemp_data.vectorize.config import VectorizeConfig

# The docstring example of the official loader, completed with nodes: the format as released.
OFFICIAL_EXAMPLE = """<?xml version="1.0" encoding="UTF-8"?>
<ArgoverseVectorMap>
 <node id="0" x="3168.066310258233" y="1674.663991981186" />
 <node id="1" x="3170.5" y="1676.25" />
 <node id="2" x="3173.0" y="1678.0" />
 <node id="9" x="3180.0" y="1690.0" height="12.5" />
 <node id="10" x="3185.0" y="1695.0" height="12.75" />
 <way lane_id="9604854">
  <tag k="has_traffic_control" v="False" />
  <tag k="turn_direction" v="NONE" />
  <tag k="is_intersection" v="False" />
  <tag k="l_neighbor_id" v="None" />
  <tag k="r_neighbor_id" v="None" />
  <nd ref="0" />
  <nd ref="1" />
  <nd ref="2" />
  <tag k="predecessor" v="9608794" />
  <tag k="predecessor" v="9609147" />
 </way>
 <way lane_id="9604855">
  <tag k="has_traffic_control" v="True" />
  <tag k="turn_direction" v="LEFT" />
  <tag k="is_intersection" v="True" />
  <tag k="l_neighbor_id" v="9604854" />
  <tag k="r_neighbor_id" v="None" />
  <nd ref="9" />
  <nd ref="10" />
  <tag k="successor" v="9604854" />
 </way>
</ArgoverseVectorMap>
"""


def _lane(i: int, pts, **kw) -> LaneSegment:
    d = dict(has_traffic_control=False, turn_direction="NONE", is_intersection=False, l_neighbor_id=None,
             r_neighbor_id=None, predecessors=None, successors=None)
    d.update(kw)
    return LaneSegment(id=i, centerline=np.asarray(pts, np.float64), **d)  # type: ignore[arg-type]


def test_reads_the_official_format(tmp_path: Path) -> None:
    path = tmp_path / "pruned_argoverse_PIT_10314_vector_map.xml"
    path.write_text(OFFICIAL_EXAMPLE)
    vm = read_vector_map(path)
    assert vm.city == "PIT" and vm.num_lanes == 2
    a, b = vm.lanes()
    assert a.id == 9604854 and not a.has_traffic_control and a.turn_direction == "NONE" and not a.is_intersection
    assert a.l_neighbor_id is None and a.r_neighbor_id is None
    assert a.predecessors == (9608794, 9609147) and a.successors is None  # absent tag: None, not ()
    np.testing.assert_array_equal(a.centerline, [[3168.066310258233, 1674.663991981186], [3170.5, 1676.25],
                                                 [3173.0, 1678.0]])
    assert b.has_traffic_control and b.turn_direction == "LEFT" and b.is_intersection
    assert b.l_neighbor_id == 9604854 and b.predecessors is None and b.successors == (9604854,)
    np.testing.assert_array_equal(b.centerline, [[3180.0, 1690.0, 12.5], [3185.0, 1695.0, 12.75]])  # heights: 3-D


def test_writer_round_trips_through_the_reader(tmp_path: Path) -> None:
    lanes = [
        _lane(7, [[0, 0], [10, 0], [20, 0.5]], predecessors=(3,), successors=(8, 9), r_neighbor_id=11),
        _lane(8, [[20, 0.5], [30, 1.0]], turn_direction="RIGHT", is_intersection=True, has_traffic_control=True,
              predecessors=(7,), successors=()),
        _lane(9, [[20, 0.5, 1.0], [25, 5, 1.5], [26.123456789012345, 12.5, 2.0]], turn_direction="LEFT",
              l_neighbor_id=8),
    ]
    path = write_vector_map(tmp_path / "pruned_argoverse_MIA_10316_vector_map.xml", lanes)
    text = path.read_text()
    assert text.count("<node ") == 7  # (20, 0.5) is shared by lanes 7 and 8, as connected lanes share nodes
    assert '<tag k="predecessor" v="7" />' in text and '<tag k="l_neighbor_id" v="None" />' in text
    back = read_vector_map(path).lanes()
    for want, got in zip(lanes, back, strict=True):
        for name in ("id", "has_traffic_control", "turn_direction", "is_intersection", "l_neighbor_id",
                     "r_neighbor_id"):
            assert getattr(got, name) == getattr(want, name), name
        # an empty successor list writes no tag and so reads back as None (the official semantics)
        assert got.predecessors == (want.predecessors or None)
        assert got.successors == (want.successors or None)
        np.testing.assert_array_equal(got.centerline, want.centerline)


def test_selected_lanes_become_lane_features(tmp_path: Path) -> None:
    lanes = [_lane(1, [[0, 0], [10, 0]], successors=(2,), is_intersection=True, has_traffic_control=True,
                   turn_direction="LEFT"),
             _lane(2, [[10, 0], [10, 3.2]], predecessors=(1,), turn_direction="RIGHT")]
    vm = read_vector_map(write_vector_map(tmp_path / "m.xml", lanes), spacing_m=0.5)
    mf = vm.select(np.array([0, 1]))
    mf.validate("test")
    assert mf.ids.tolist() == [1, 2]
    assert set(mf.kind.tolist()) == {int(MapKind.LANE)}
    assert set(mf.polyline_type.tolist()) == {int(PolylineType.LANE_SURFACE_STREET)}
    assert mf.lane_flags.tolist() == [int(LaneFlag.INTERSECTION | LaneFlag.TRAFFIC_CONTROL | LaneFlag.TURN_LEFT),
                                      int(LaneFlag.TURN_RIGHT)]
    assert mf.entry_lanes[0].tolist() == [] and mf.exit_lanes[0].tolist() == [2]
    assert mf.entry_lanes[1].tolist() == [1] and mf.exit_lanes[1].tolist() == []
    p0 = mf.feature_points(0)
    assert len(p0) == 21 and np.allclose(p0[:, 0], np.linspace(0, 10, 21)) and np.all(p0[:, 2] == 0)  # densified
    p1 = mf.feature_points(1)
    assert len(p1) == 8 and np.allclose(np.diff(p1[:, 1]), 3.2 / 7)  # ceil(3.2 / 0.5) = 7 pieces
    assert vm.select(np.array([1])).ids.tolist() == [2]


BAD_MAPS = [
    ("unknown_element", lambda s: s.replace("<node id=\"2\"", "<relation id=\"5\" /><node id=\"2\""),
     "unknown element <relation>"),
    ("bad_bool", lambda s: s.replace('v="False" />\n  <tag k="turn_direction" v="NONE"',
                                     'v="no" />\n  <tag k="turn_direction" v="NONE"', 1),
     "lane 9604854: tag has_traffic_control is 'no', expected 'True' or 'False'"),
    ("bad_turn", lambda s: s.replace('v="LEFT"', 'v="UTURN"'), "turn_direction is 'UTURN'"),
    ("missing_tag", lambda s: s.replace('  <tag k="is_intersection" v="False" />\n', "", 1),
     "lane 9604854: missing tag\\(s\\) is_intersection"),
    ("dangling_ref", lambda s: s.replace('<nd ref="2" />', '<nd ref="77" />'), "nd ref 77 is not a node"),
    ("duplicate_lane", lambda s: s.replace('lane_id="9604855"', 'lane_id="9604854"'), "lane_id 9604854 appears twice"),
    ("duplicate_node", lambda s: s.replace('<node id="1"', '<node id="0"'), "node id 0 appears twice"),
    ("bad_coordinate", lambda s: s.replace('x="3170.5"', 'x="abc"'), "x is 'abc', not a number"),
    ("nan_coordinate", lambda s: s.replace('x="3170.5"', 'x="nan"'), "not finite"),
    ("bad_neighbor", lambda s: s.replace('k="l_neighbor_id" v="9604854"', 'k="l_neighbor_id" v="left"'),
     "l_neighbor_id is 'left', not an integer"),
    ("one_node", lambda s: s.replace('  <nd ref="10" />\n', ""), "centerline has 1 node"),
    ("not_xml", lambda s: s[: len(s) // 2], "not well-formed XML"),
]


@pytest.mark.parametrize(("edit", "message"), [(e, m) for _, e, m in BAD_MAPS], ids=[n for n, _, _ in BAD_MAPS])
def test_bad_maps_are_refused_naming_the_file(tmp_path: Path, edit, message: str) -> None:
    path = tmp_path / "pruned_argoverse_PIT_10314_vector_map.xml"
    path.write_text(edit(OFFICIAL_EXAMPLE))
    assert path.read_text() != OFFICIAL_EXAMPLE
    with pytest.raises(VectorMapError, match=rf"^{re.escape(str(path))}: .*{message}"):
        read_vector_map(path)


def test_find_city_map(tmp_path: Path) -> None:
    write_city_map(tmp_path, "PIT", blocks=2)
    assert find_city_map(tmp_path, "PIT").name == "pruned_argoverse_PIT_10314_vector_map.xml"
    with pytest.raises(VectorMapError, match=r"no vector map for city MIA"):
        find_city_map(tmp_path, "MIA")
    with pytest.raises(VectorMapError, match="map folder not found"):
        find_city_map(tmp_path / "nope", "PIT")


# ---- the spatial index ----

def brute_force(boxes: np.ndarray, q: tuple[float, float, float, float]) -> np.ndarray:
    x0, y0, x1, y1 = q
    return np.flatnonzero((boxes[:, 0] <= x1) & (boxes[:, 2] >= x0) & (boxes[:, 1] <= y1) & (boxes[:, 3] >= y0))


@st.composite
def boxes_and_queries(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    n = draw(st.integers(0, 300))
    lo = rng.uniform(-500, 500, (n, 2))
    size = rng.exponential(draw(st.sampled_from([1.0, 20.0, 200.0])), (n, 2))
    boxes = np.concatenate([lo, lo + size], axis=1)
    qs = []
    for _ in range(10):
        c = rng.uniform(-700, 700, 2)
        r = rng.uniform(0, 150, 2)
        qs.append((c[0] - r[0], c[1] - r[1], c[0] + r[0], c[1] + r[1]))
    return boxes, qs, draw(st.sampled_from([5.0, 50.0, 400.0]))


@settings(max_examples=80, deadline=None)
@given(boxes_and_queries())
def test_grid_index_equals_a_scan_of_every_box(case) -> None:
    boxes, queries, cell = case
    index = GridIndex.build(boxes, cell)
    for q in queries:
        np.testing.assert_array_equal(index.query(*q), brute_force(boxes, q))


def test_grid_index_edge_cases() -> None:
    boxes = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [5, 5, 5, 5]], np.float64)  # the last is a point
    index = GridIndex.build(boxes, 4.0)
    assert index.query(10, 10, 12, 12).tolist() == [0]  # touching counts
    assert index.query(5, 5, 5, 5).tolist() == [0, 2]
    assert index.query(100, 100, 200, 200).tolist() == []  # outside the grid
    assert index.query(-50, -50, 100, 100).tolist() == [0, 1, 2]
    assert index.query(3, 3, 1, 1).tolist() == []  # inverted box
    assert GridIndex.build(np.zeros((0, 4))).query(0, 0, 1, 1).tolist() == []
    with pytest.raises(ValueError, match="xmin <= xmax"):
        GridIndex.build(np.array([[1.0, 0, 0, 1]]))


def test_a_query_visits_only_nearby_lanes(tmp_path: Path) -> None:
    vm = read_vector_map(write_city_map(tmp_path, "MIA", blocks=30))
    assert vm.num_lanes == 14880
    box = (1000.0, 1000.0, 1250.0, 1250.0)
    got = vm.query_box(*box)
    np.testing.assert_array_equal(got, brute_force(vm.boxes, box))
    # the cells a 250 m box overlaps hold a few hundred lanes of the 14,880
    nx, _ = vm.index.shape
    x0, y0 = ((np.array(box[:2]) - vm.index.origin) // vm.index.cell_m).astype(int)
    x1, y1 = ((np.array(box[2:]) - vm.index.origin) // vm.index.cell_m).astype(int)
    visited = sum(int(vm.index.cell_start[r * nx + x1 + 1] - vm.index.cell_start[r * nx + x0])
                  for r in range(y0, y1 + 1))
    assert len(got) <= visited < vm.num_lanes / 20


# ---- maps in conversions ----

@pytest.fixture(scope="module")
def grid_map_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 4.2 km grid cities with 100 m lane segments (3,696 lanes each): they cover the real sequences' city
    # coordinates (MIA x 80-710, y 1690-3760; PIT x 2140-4110, y 690-2280).
    d = tmp_path_factory.mktemp("maps")
    write_city_map(d, "MIA", blocks=21, block_m=200.0, segment_m=100.0)
    write_city_map(d, "PIT", blocks=21, block_m=200.0, segment_m=100.0)
    return d


def test_scene_lanes_are_those_near_the_targets(real_av1_files: list[Path], grid_map_dir: Path) -> None:
    maps = CityMaps(grid_map_dir)
    for path in real_av1_files[:8]:
        scene = read_av1_file(path, maps=maps, map_radius_m=120.0)
        vm = maps(scene.city, path)
        pts = scene.tracks.position[scene.tracks_to_predict, :20, :2][scene.tracks.valid[scene.tracks_to_predict, :20]]
        lo, hi = pts.min(axis=0) - 120.0, pts.max(axis=0) + 120.0
        want = brute_force(vm.boxes, (lo[0], lo[1], hi[0], hi[1]))
        assert len(want) > 0 and scene.map.ids.tolist() == vm.lane_ids[want].tolist()
        assert len(want) < vm.num_lanes / 10
        spacing = np.linalg.norm(np.diff(scene.map.feature_points(0)[:, :2], axis=0), axis=1)
        assert spacing.max() <= 0.5 + 1e-9  # densified for the 1 m break distance


def test_convert_with_a_map_dir_fills_the_map_columns(real_av1_files: list[Path], grid_map_dir: Path,
                                                      tmp_path: Path) -> None:
    out = tmp_path / "with-map"
    convert_av1(real_av1_files[:4], out, map_dir=grid_map_dir)
    data = read_all(out, columns=["map_valid", "map_type", "map_feature_id"])
    assert data["map_valid"].any(axis=(1, 2)).all()
    assert set(np.unique(data["map_type"])) <= {0, int(PolylineType.LANE_SURFACE_STREET)}
    assert read_manifest(out)["av1"]["map_dir"] == str(grid_map_dir)
    no_map = tmp_path / "no-map"
    convert_av1(real_av1_files[:4], no_map)
    assert not read_all(no_map, columns=["map_valid"])["map_valid"].any()


def test_a_missing_city_map_names_the_folder_and_the_sequence(real_av1_files: list[Path], tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    write_city_map(maps, "PIT", blocks=2)
    mia = next(p for p in real_av1_files if "MIA" in p.read_text().split("\n", 2)[1])
    with pytest.raises(VectorMapError, match=rf"{re.escape(str(maps))}: no vector map for city MIA .*needed by "
                                              rf"{re.escape(str(mia))}"):
        convert_av1([mia], tmp_path / "out", map_dir=maps)
    assert not (tmp_path / "out").exists()


def test_grid_city_lanes_are_consistent() -> None:
    lanes = grid_city_lanes(blocks=2, block_m=100.0)
    ids = {ln.id for ln in lanes}
    assert len(ids) == len(lanes) == 3 * 2 * 2 * 8
    for ln in lanes:
        for other in (ln.predecessors or ()) + (ln.successors or ()) + (ln.l_neighbor_id,):
            assert other in ids


def test_targets_all_takes_the_map_around_every_track_seen_now(real_av1_files: list[Path], grid_map_dir: Path,
                                                               tmp_path: Path) -> None:
    path = real_av1_files[2]
    maps = CityMaps(grid_map_dir)
    seq = parse_sequence_csv(path)
    vm = maps(seq.city, path)
    agent_only = scene_from_sequence(seq, vector_map=vm)
    wide = scene_from_sequence(seq, vector_map=vm, map_around_all=True)
    box = map_query_box(seq, np.flatnonzero(seq.valid[:, 19]), 100.0)
    assert wide.map.ids.tolist() == vm.lane_ids[brute_force(vm.boxes, box)].tolist()
    assert set(agent_only.map.ids.tolist()) < set(wide.map.ids.tolist())
    out = tmp_path / "all"
    convert_av1([path], out, VectorizeConfig.for_dataset("av1", targets="all"), map_dir=grid_map_dir)
    assert read_all(out, columns=["map_valid"])["map_valid"].any(axis=(1, 2)).all()
