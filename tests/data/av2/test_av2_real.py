"""The real Argoverse 2 scenario and map: parsed values against a row-by-row reading, and the round trip
parquet → shards → world frame."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from kemp_data.av2 import read_av2_scenario
from kemp_data.av2.map_json import BOUNDARY_ID_OFFSET, MARK_TYPE_MAP, read_map_json
from kemp_data.conversion import convert_av2
from kemp_data.scene import LaneFlag, MapKind, ObjectType, PolylineType, TrackCategory
from kemp_data.shards.reader import read_all, read_manifest
from kemp_data.shards.tracks import iter_scenario_tracks
from kemp_data.vectorize.sample import to_world_frame

from _support.av2_reference import REAL_ID, reference_map, reference_rows

pytestmark = pytest.mark.slow  # the real AV2 sample, converted and read back; not in the fast tier


@pytest.fixture(scope="module")
def parquet(real_av2_dir: Path) -> Path:
    return real_av2_dir / f"scenario_{REAL_ID}.parquet"


@pytest.fixture(scope="module")
def map_json(real_av2_dir: Path) -> Path:
    return real_av2_dir / f"log_map_archive_{REAL_ID}.json"


@pytest.fixture(scope="module")
def converted(real_av2_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("av2") / "shards"
    convert_av2([real_av2_dir.parent], out, targets="scored")
    return out


def test_tracks_equal_the_parquet_rows(real_av2_dir: Path, parquet: Path) -> None:
    scene = read_av2_scenario(real_av2_dir)
    ref = reference_rows(parquet)
    tr = scene.tracks
    assert scene.dataset == "av2" and scene.scenario_id == REAL_ID and scene.city == "austin"
    assert tr.num_tracks == 58 and tr.num_steps == 110 and scene.current_index == 49
    assert list(scene.track_names) == sorted({k[0] for k in ref})  # av2's groupby order: "AV" sorts last
    assert scene.track_names[-1] == "AV" and scene.sdc_index == 57
    assert [scene.track_names[i] for i in scene.tracks_to_predict] == ["138951"]  # the focal track
    assert tr.valid.sum() == len(ref) == 2434
    for (name, step), row in ref.items():
        i = scene.track_names.index(name)
        assert tr.valid[i, step]
        assert tr.position[i, step, 0] == row["position_x"] and tr.position[i, step, 1] == row["position_y"]
        assert abs(tr.heading[i, step] - row["heading"]) < 1e-6
        assert abs(tr.velocity[i, step, 0] - row["velocity_x"]) < 1e-5
        assert abs(tr.velocity[i, step, 1] - row["velocity_y"]) < 1e-5
        assert scene.track_source_types[i] == row["object_type"]
        assert scene.track_category[i] == row["object_category"]
    assert Counter(scene.track_source_types) == {"vehicle": 32, "pedestrian": 12, "static": 8,
                                                 "riderless_bicycle": 4, "background": 2}
    assert Counter(scene.track_category.tolist()) == {0: 51, 1: 5, 2: 1, 3: 1}
    assert Counter(tr.object_type.tolist()) == {int(ObjectType.VEHICLE): 32, int(ObjectType.PEDESTRIAN): 12,
                                                int(ObjectType.OTHER): 14}
    assert scene.track_category[scene.track_names.index("138951")] == TrackCategory.FOCAL_TRACK
    np.testing.assert_allclose(np.diff(scene.timestamps_s), 0.1, atol=1e-6)
    assert scene.timestamps_s[0] == 315986559459579008 / 1e9


def test_scored_targets(real_av2_dir: Path) -> None:
    scene = read_av2_scenario(real_av2_dir, targets="scored")
    assert [scene.track_names[i] for i in scene.tracks_to_predict] == ["138951", "139344"]


def test_map_features_follow_the_json(map_json: Path) -> None:
    ref = reference_map(map_json)
    mf = read_map_json(map_json)
    mf.validate("real map")
    kinds = Counter(mf.kind.tolist())
    assert kinds[int(MapKind.LANE)] == 71 and kinds[int(MapKind.CROSSWALK)] == 6
    assert kinds[int(MapKind.DRIVABLE_AREA)] == 2
    lanes = np.flatnonzero(mf.kind == int(MapKind.LANE))
    assert mf.ids[lanes].tolist() == sorted(int(k) for k in ref["lane_segments"])
    for i in lanes:
        lane = ref["lane_segments"][str(mf.ids[i])]
        assert mf.entry_lanes[i].tolist() == lane["predecessors"] and mf.exit_lanes[i].tolist() == lane["successors"]
        want = {"VEHICLE": PolylineType.LANE_SURFACE_STREET, "BIKE": PolylineType.LANE_BIKE}[lane["lane_type"]]
        assert mf.polyline_type[i] == want
        assert bool(mf.lane_flags[i] & LaneFlag.INTERSECTION) == lane["is_intersection"]
        pts = mf.feature_points(i)
        center = np.array([[p["x"], p["y"], p["z"]] for p in lane["centerline"]])
        # densified: every JSON vertex kept, in order, nothing more than 0.5 m apart
        assert np.all(np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1) <= 0.5 + 1e-9)
        assert all(np.any(np.all(np.isclose(pts, c), axis=1)) for c in center)
        np.testing.assert_array_equal(pts[[0, -1]], center[[0, -1]])
    assert Counter(mf.polyline_type[lanes].tolist()) == {int(PolylineType.LANE_BIKE): 37,
                                                         int(PolylineType.LANE_SURFACE_STREET): 34}
    assert int(sum(bool(f & LaneFlag.INTERSECTION) for f in mf.lane_flags[lanes])) == 32
    # road lines: the painted boundaries, each geometry once
    painted = {(side, int(k)) for k, ln in ref["lane_segments"].items() for side in ("left", "right")
               if ln[f"{side}_lane_mark_type"] != "NONE"}
    lines = np.flatnonzero(mf.kind == int(MapKind.ROAD_LINE))
    assert 0 < len(lines) <= len(painted)
    for i in lines:
        lane_id, side = divmod(int(mf.ids[i]) - BOUNDARY_ID_OFFSET, 2)
        lane = ref["lane_segments"][str(lane_id)]
        s = ("left", "right")[side]
        assert (s, lane_id) in painted
        assert mf.polyline_type[i] == MARK_TYPE_MAP[lane[f"{s}_lane_mark_type"]]
    for i in np.flatnonzero(mf.kind == int(MapKind.CROSSWALK)):
        pc = ref["pedestrian_crossings"][str(mf.ids[i])]
        corners = [pc["edge1"][0], pc["edge1"][1], pc["edge2"][1], pc["edge2"][0]]
        pts = mf.feature_points(i)
        for c in corners:
            assert np.any(np.all(np.isclose(pts, [c["x"], c["y"], c["z"]]), axis=1))
        np.testing.assert_array_equal(pts[0], [corners[0]["x"], corners[0]["y"], corners[0]["z"]])


def test_round_trip_shards_to_world_equals_the_parquet(converted: Path, parquet: Path) -> None:
    data = read_all(converted)
    ref = reference_rows(parquet)
    names = sorted({k[0] for k in ref})
    assert data["scenario_id"].tolist() == [REAL_ID, REAL_ID]
    assert [names[t] for t in data["track_id"]] == ["138951", "139344"]
    for k in range(2):
        name = names[data["track_id"][k]]
        origin = np.array([data["origin_x"][k], data["origin_y"][k]])
        assert abs(data["origin_heading"][k] - ref[(name, 49)]["heading"]) < 1e-6
        for prefix, steps in (("hist", range(0, 50)), ("fut", range(50, 110))):
            world = to_world_frame(data[f"{prefix}_xy"][k].astype(np.float64), origin, data["origin_heading"][k])
            for j, step in enumerate(steps):
                row = ref.get((name, step))
                assert bool(data[f"{prefix}_valid"][k, j]) == (row is not None)
                if row is not None:
                    assert np.hypot(world[j, 0] - row["position_x"], world[j, 1] - row["position_y"]) < 1e-3
        for n, tid in enumerate(data["nbr_track_id"][k]):
            if tid < 0:
                continue
            world = to_world_frame(data["nbr_xy"][k, n].astype(np.float64), origin, data["origin_heading"][k])
            for step in range(50):
                row = ref.get((names[tid], step))
                assert bool(data["nbr_valid"][k, n, step]) == (row is not None)
                if row is not None:
                    assert np.hypot(world[step, 0] - row["position_x"], world[step, 1] - row["position_y"]) < 1e-3
    assert data["map_valid"].any()
    assert set(np.unique(data["map_type"])) - {0} <= {int(t) for t in PolylineType}


def test_ground_truth_tracks_and_manifest(converted: Path, parquet: Path) -> None:
    ref = reference_rows(parquet)
    (st,) = list(iter_scenario_tracks(converted))
    names = sorted({k[0] for k in ref})
    assert list(st.track_name) == [names[i] for i in st.track_id]
    assert [st.track_name[i] for i in st.tracks_to_predict] == ["138951", "139344"]
    assert st.track_name[st.sdc_index] == "AV"
    m = read_manifest(converted)
    assert m["dataset"] == "av2" and m["av2"]["targets"] == "scored"
    assert [Path(s["path"]).name for s in m["sources"]] == [parquet.name]
    assert m["config"]["num_history"] == 50 and m["config"]["num_future"] == 60
