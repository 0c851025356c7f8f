"""Agent-centric samples: frames round-trip to the proto's world coordinates, and targets, neighbours, map
segments and traffic lights are selected and ordered as documented.

World-frame truth is read from the parsed Scenario message (`case.proto`), independently of both decoders.
"""

from __future__ import annotations

import numpy as np
import pytest

from kemp_data.scene import POLYGON_KINDS, ObjectType
from kemp_data.shards.schema import columns
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.vectorize.sample import select_targets, to_agent_frame, to_world_frame, vectorize_scene, wrap_angle
from kemp_data.womd.adapter import decode_scenario

from _support.vectorize_reference import map_query_distance, split_segments_reference

WOMD = VectorizeConfig.for_dataset("womd")
CONFIGS = {
    "womd-default": WOMD,
    "all-targets": VectorizeConfig.for_dataset("womd", targets="all"),
    # Windows reaching before the first and after the last step; small caps so that truncation matters.
    "long-windows-small-caps": VectorizeConfig(num_history=15, num_future=85, targets="all", max_neighbors=5,
                                               max_polylines=12, points_per_polyline=7, max_signals=3),
}


def _samples(case, config: VectorizeConfig) -> dict[str, np.ndarray]:
    key = f"samples-{id(config)}"
    if key not in case._cache:
        case._cache[key] = vectorize_scene(case.scene, config)[0]
    return case._cache[key]


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(wrap_angle(np.asarray(a, np.float64) - np.asarray(b, np.float64)))


# ---------------------------------------------------------------------------------------------------------
# Frames


def test_frame_transforms_are_inverse() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1e4, 1e4, (50, 7, 2))
    origin, heading = np.array([8123.4, -311.2]), 2.9
    np.testing.assert_allclose(to_world_frame(to_agent_frame(xy, origin, heading), origin, heading), xy, atol=1e-8)
    # The agent's own heading is the +x axis: a point 1 m ahead of the origin is (1, 0).
    ahead = origin + [np.cos(heading), np.sin(heading)]
    np.testing.assert_allclose(to_agent_frame(ahead, origin, heading), [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(to_agent_frame(origin + [-np.sin(heading), np.cos(heading)], origin, heading),
                               [0.0, 1.0], atol=1e-9)  # left is +y


@pytest.mark.parametrize("config_name", list(CONFIGS), ids=list(CONFIGS))
def test_round_trip_to_world_frame(womd_case, config_name: str) -> None:
    config = CONFIGS[config_name]
    out = _samples(womd_case, config)
    msg = womd_case.proto
    cur = msg.current_time_index
    num_steps = len(msg.timestamps_seconds)
    assert len(out["track_id"]) > 0
    for i in range(len(out["track_id"])):
        t = int(out["track_index"][i])
        track = msg.tracks[t]
        assert out["track_id"][i] == track.id
        assert out["object_type"][i] == track.object_type
        origin = np.array([out["origin_x"][i], out["origin_y"][i]])
        heading = float(out["origin_heading"][i])
        now = track.states[cur]
        assert (origin[0], origin[1]) == (now.center_x, now.center_y)
        assert heading == np.float32(now.heading)
        for prefix, first, length in (("hist", cur - config.num_history + 1, config.num_history),
                                      ("fut", cur + 1, config.num_future)):
            steps = np.arange(first, first + length)
            exists = (steps >= 0) & (steps < num_steps)
            states = [track.states[s] if e else None for s, e in zip(steps, exists, strict=True)]
            want_valid = np.array([st is not None and st.valid for st in states])
            valid = out[f"{prefix}_valid"][i]
            np.testing.assert_array_equal(valid, want_valid, f"{prefix}_valid of sample {i}")
            good = [st for st, v in zip(states, want_valid, strict=True) if v]
            xy = to_world_frame(out[f"{prefix}_xy"][i][valid], origin, heading)
            np.testing.assert_allclose(xy, [(s.center_x, s.center_y) for s in good], rtol=0, atol=1e-3)
            vel = to_world_frame(out[f"{prefix}_vel"][i][valid], np.zeros(2), heading)
            np.testing.assert_allclose(vel, [(s.velocity_x, s.velocity_y) for s in good], rtol=0, atol=1e-4)
            assert (_angle_diff(out[f"{prefix}_heading"][i][valid] + heading, [s.heading for s in good]) < 1e-4).all()
            # Padding never carries values.
            assert (out[f"{prefix}_xy"][i][~valid] == 0).all() and (out[f"{prefix}_vel"][i][~valid] == 0).all()
            assert (out[f"{prefix}_heading"][i][~valid] == 0).all()
            if prefix == "hist":
                np.testing.assert_array_equal(out["hist_size"][i][valid],
                                              np.array([(s.length, s.width) for s in good], np.float32))
        # The current step is the last history step, at the origin, heading 0.
        assert out["hist_valid"][i, -1]
        np.testing.assert_allclose(out["hist_xy"][i, -1], [0.0, 0.0], atol=1e-6)
        assert abs(out["hist_heading"][i, -1]) < 1e-6


@pytest.mark.parametrize("config_name", list(CONFIGS), ids=list(CONFIGS))
def test_neighbours_round_trip_to_world_frame(womd_case, config_name: str) -> None:
    config = CONFIGS[config_name]
    out = _samples(womd_case, config)
    msg = womd_case.proto
    index_of = {tr.id: k for k, tr in enumerate(msg.tracks)}
    steps = np.arange(msg.current_time_index - config.num_history + 1, msg.current_time_index + 1)
    for i in range(len(out["track_id"])):
        origin, heading = np.array([out["origin_x"][i], out["origin_y"][i]]), float(out["origin_heading"][i])
        for n, nid in enumerate(out["nbr_track_id"][i]):
            if nid < 0:
                continue
            track = msg.tracks[index_of[int(nid)]]
            assert out["nbr_type"][i, n] == track.object_type
            want = np.array([0 <= s < len(track.states) and track.states[s].valid for s in steps])
            np.testing.assert_array_equal(out["nbr_valid"][i, n], want)
            good = [track.states[s] for s, v in zip(steps, want, strict=True) if v]
            xy = to_world_frame(out["nbr_xy"][i, n][want], origin, heading)
            np.testing.assert_allclose(xy, [(s.center_x, s.center_y) for s in good], rtol=0, atol=1e-3)
            assert (_angle_diff(out["nbr_heading"][i, n][want] + heading, [s.heading for s in good]) < 1e-4).all()


@pytest.mark.parametrize("config_name", list(CONFIGS), ids=list(CONFIGS))
def test_columns_follow_the_schema(womd_case, config_name: str) -> None:
    config = CONFIGS[config_name]
    out = _samples(womd_case, config)
    spec = columns(config)
    assert set(out) == set(spec)
    n = len(out["track_id"])
    for name, (dtype, shape) in spec.items():
        assert out[name].shape == (n, *shape), name
        assert out[name].dtype.kind == "U" if dtype.kind == "U" else out[name].dtype == dtype, name
    assert (out["scenario_id"] == womd_case.scene.scenario_id).all()


# ---------------------------------------------------------------------------------------------------------
# Target selection


def test_real_targets_are_the_tracks_to_predict(real_case) -> None:
    out, skipped = vectorize_scene(real_case.scene, WOMD)
    assert out["track_id"].tolist() == [2320, 1676, 1675]
    assert out["track_index"].tolist() == [72, 43, 42]
    assert out["difficulty"].tolist() == [1, 1, 2]
    assert out["object_type"].tolist() == [ObjectType.PEDESTRIAN, ObjectType.VEHICLE, ObjectType.VEHICLE]
    assert not out["is_sdc"].any()
    assert skipped == 0


def test_all_targets_are_the_tracks_valid_now(womd_case) -> None:
    msg, scene = womd_case.proto, womd_case.scene
    valid_now = [k for k, tr in enumerate(msg.tracks) if tr.states[msg.current_time_index].valid]
    out = _samples(womd_case, CONFIGS["all-targets"])
    assert out["track_index"].tolist() == valid_now
    if womd_case.name == "real":
        assert len(valid_now) == 50
    assert out["is_sdc"].tolist() == [k == scene.sdc_index for k in valid_now]
    difficulty = dict(zip(scene.tracks_to_predict.tolist(), scene.predict_difficulty.tolist(), strict=True))
    assert out["difficulty"].tolist() == [difficulty.get(k, 0) for k in valid_now]


@pytest.mark.parametrize(
    ("targets", "types", "expected_ids"),
    [
        ("tracks_to_predict", (ObjectType.PEDESTRIAN,), [2320]),
        ("tracks_to_predict", (ObjectType.VEHICLE,), [1676, 1675]),
        ("tracks_to_predict", (ObjectType.CYCLIST,), []),
        ("tracks_to_predict", (ObjectType.PEDESTRIAN, ObjectType.VEHICLE), [2320, 1676, 1675]),
        ("all", (ObjectType.VEHICLE,), None),
        ("all", (ObjectType.CYCLIST, ObjectType.PEDESTRIAN), None),
    ],
    ids=["ttp-pedestrian", "ttp-vehicle", "ttp-cyclist-none", "ttp-two-types", "all-vehicle", "all-cyc-ped"],
)
def test_target_type_filter(real_case, targets: str, types: tuple[ObjectType, ...],
                            expected_ids: list[int] | None) -> None:
    msg = real_case.proto
    config = VectorizeConfig.for_dataset("womd", targets=targets, target_types=types)
    out, _ = vectorize_scene(real_case.scene, config)
    if expected_ids is None:  # every track of those types valid now, in track order
        expected_ids = [tr.id for tr in msg.tracks
                        if tr.object_type in types and tr.states[msg.current_time_index].valid]
        assert expected_ids
    assert out["track_id"].tolist() == expected_ids
    assert set(out["object_type"].tolist()) <= {int(t) for t in types}
    assert out["hist_xy"].shape == (len(expected_ids), 11, 2)


def test_target_invalid_now_is_skipped_and_counted(womd_fixture_files) -> None:
    from kemp_data.io.tfrecord import read_tfrecord
    from kemp_data.womd.proto import parse_scenario

    msg = parse_scenario(next(read_tfrecord(womd_fixture_files[0])).payload)
    dropped = msg.tracks_to_predict[0].track_index
    msg.tracks[dropped].states[msg.current_time_index].valid = False
    scene = decode_scenario(msg.SerializeToString())
    idx, skipped = select_targets(scene, WOMD)
    assert skipped == 1
    assert dropped not in idx.tolist()
    out, skipped = vectorize_scene(scene, WOMD)
    assert skipped == 1
    assert len(out["track_id"]) == len(msg.tracks_to_predict) - 1


@pytest.mark.parametrize(
    ("overrides", "pattern"),
    [
        ({"points_per_polyline": 1}, "points_per_polyline must be >= 2"),
        ({"num_history": 0}, "num_history must be >= 1"),
        ({"max_neighbors": -1}, "max_neighbors must be >= 0"),
        ({"break_distance_m": 0.0}, "break_distance_m must be > 0"),
        ({"targets": "some"}, "targets must be 'tracks_to_predict' or 'all'"),
    ],
    ids=["points", "history", "neighbours", "break", "targets"],
)
def test_config_rejects_contradictions(overrides: dict, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        VectorizeConfig(**overrides)


# ---------------------------------------------------------------------------------------------------------
# Neighbours


@pytest.mark.parametrize("config_name", list(CONFIGS), ids=list(CONFIGS))
def test_neighbours_nearest_first_and_padded(womd_case, config_name: str) -> None:
    config = CONFIGS[config_name]
    out = _samples(womd_case, config)
    tracks = womd_case.scene.tracks
    steps = np.arange(womd_case.scene.current_index - config.num_history + 1, womd_case.scene.current_index + 1)
    inside = (steps >= 0) & (steps < tracks.num_steps)
    hvalid = np.zeros((tracks.num_tracks, len(steps)), bool)
    hvalid[:, inside] = tracks.valid[:, steps[inside]]
    for i in range(len(out["track_id"])):
        t = int(out["track_index"][i])
        origin = np.array([out["origin_x"][i], out["origin_y"][i]])
        ids = out["nbr_track_id"][i]
        real = ids >= 0
        k = int(real.sum())
        assert real[:k].all() and not real[k:].any(), "padding is not at the end"
        assert out["track_id"][i] not in ids, "the target is its own neighbour"
        assert len(set(ids[real].tolist())) == k
        pad = ~real
        assert not out["nbr_valid"][i][pad].any()
        assert (out["nbr_xy"][i][pad] == 0).all() and (out["nbr_type"][i][pad] == 0).all()
        assert out["nbr_valid"][i][real].any(axis=1).all(), "a neighbour never seen in the history"

        # Distance of each candidate at its last seen history position, from the scene.
        cand = [a for a in range(tracks.num_tracks) if a != t and hvalid[a].any()]
        last = {a: steps[np.flatnonzero(hvalid[a])[-1]] for a in cand}
        dist = {int(tracks.ids[a]): float(np.hypot(*(tracks.position[a, last[a], :2] - origin))) for a in cand}
        kept = [dist[int(x)] for x in ids[real]]
        assert kept == sorted(kept), "neighbours not nearest first"
        assert k == min(config.max_neighbors, len(cand))
        assert kept == sorted(dist.values())[:k], "a nearer candidate was left out"


# ---------------------------------------------------------------------------------------------------------
# Map segments


@pytest.mark.parametrize("config_name", list(CONFIGS), ids=list(CONFIGS))
def test_map_segments_nearest_to_the_query_point(womd_case, config_name: str) -> None:
    config = CONFIGS[config_name]
    out = _samples(womd_case, config)
    scene = womd_case.scene
    ref = split_segments_reference(scene.map.point_offsets, scene.map.points,
                                   np.isin(scene.map.kind, [int(k) for k in POLYGON_KINDS]),
                                   config.break_distance_m, config.points_per_polyline)
    query_agent = np.array(config.map_center_offset_m)
    index_of = {int(fid): fi for fi, fid in enumerate(scene.map.ids)}
    for i in range(len(out["track_id"])):
        origin, heading = np.array([out["origin_x"][i], out["origin_y"][i]]), float(out["origin_heading"][i])
        valid = out["map_valid"][i]
        real = valid.any(axis=1)
        k = int(real.sum())
        assert real[:k].all() and not real[k:].any()
        assert k == min(config.max_polylines, len(ref.xy))
        assert (out["map_feature_id"][i][~real] == -1).all() and (out["map_type"][i][~real] == 0).all()
        assert (out["map_xy"][i][~valid] == 0).all()
        # Ordered by distance (agent frame, float32) from the query point 30 m ahead.
        d = map_query_distance(out["map_xy"][i][:k].astype(np.float64), valid[:k], query_agent)
        assert (np.diff(d) >= -1e-3).all(), "map segments not nearest first"
        # The kept segments are the k nearest of all (world frame, float64).
        query_world = to_world_frame(query_agent, origin, heading)
        all_d = np.sort(map_query_distance(ref.xy, ref.valid, query_world))
        np.testing.assert_allclose(d, all_d[:k], rtol=0, atol=1e-3)
        # Each segment's feature id and type are those of a real feature, and its points come from it.
        for s in range(k):
            fi = index_of[int(out["map_feature_id"][i, s])]
            assert out["map_type"][i, s] == scene.map.polyline_type[fi]
            world = to_world_frame(out["map_xy"][i, s][valid[s]], origin, heading)
            own = scene.map.feature_points(fi)[:, :2]
            assert (np.abs(world[:, None, :] - own[None]).max(axis=-1).min(axis=1) < 1e-3).all()
        norm = np.hypot(*out["map_dir"][i][valid].T)
        assert (np.isclose(norm, 1.0, atol=1e-5) | (norm == 0)).all()


# ---------------------------------------------------------------------------------------------------------
# Traffic lights


@pytest.mark.parametrize("config_name", list(CONFIGS), ids=list(CONFIGS))
def test_traffic_lights_equal_the_signals_at_history_steps(womd_case, config_name: str) -> None:
    config = CONFIGS[config_name]
    out = _samples(womd_case, config)
    msg = womd_case.proto
    cur, h = msg.current_time_index, config.num_history
    history = range(cur - h + 1, cur + 1)
    observed: dict[tuple[int, int], int] = {}  # (step, lane id) → state, read from the proto
    stop: dict[int, tuple[float, float]] = {}  # lane id → stop point of its latest observation
    for step in history:
        if 0 <= step < len(msg.dynamic_map_states):
            for ls in msg.dynamic_map_states[step].lane_states:
                observed[(step, ls.lane)] = ls.state
                stop[ls.lane] = (ls.stop_point.x, ls.stop_point.y)
    lanes = sorted(stop)
    assert lanes or womd_case.name != "real"
    for i in range(len(out["track_id"])):
        origin, heading = np.array([out["origin_x"][i], out["origin_y"][i]]), float(out["origin_heading"][i])
        ids = out["tl_lane_id"][i]
        real = ids >= 0
        k = int(real.sum())
        assert real[:k].all() and not real[k:].any()
        assert k == min(config.max_signals, len(lanes))
        assert set(ids[real].tolist()) <= set(lanes)
        assert not out["tl_valid"][i][~real].any() and (out["tl_state"][i][~real] == 0).all()
        for r in range(k):
            lane = int(ids[r])
            for j, step in enumerate(history):
                assert out["tl_valid"][i, r, j] == ((step, lane) in observed)
                assert out["tl_state"][i, r, j] == observed.get((step, lane), 0)
            world = to_world_frame(out["tl_stop_xy"][i, r].astype(np.float64), origin, heading)
            np.testing.assert_allclose(world, stop[lane], rtol=0, atol=1e-3)
        # Nearest stop point first, and no nearer lane left out.
        d = np.hypot(*out["tl_stop_xy"][i, :k].astype(np.float64).T)
        assert (np.diff(d) >= -1e-3).all()
        all_d = sorted(float(np.hypot(*(np.array(stop[ln]) - origin))) for ln in lanes)
        np.testing.assert_allclose(d, all_d[:k], rtol=0, atol=1e-3)


def test_real_traffic_lights_cover_all_12_lanes(real_case) -> None:
    out, _ = vectorize_scene(real_case.scene, WOMD)
    assert ((out["tl_lane_id"] >= 0).sum(axis=1) == 12).all()
    assert out["tl_valid"][:, :12].all()  # every one of the 12 lanes is observed at every history step
