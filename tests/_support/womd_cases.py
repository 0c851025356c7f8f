"""Builders of WOMD metric test cases: the spec §13 vectors and random realistic scenarios."""

from __future__ import annotations

import numpy as np

from kemp_metrics.womd import GroundTruth, MotionMetricsConfig, Predictions, StepConfig

# ------------------------------------------------------------------ spec §13.1, config T
CONFIG_T = MotionMetricsConfig(
    track_steps_per_second=10,
    prediction_steps_per_second=10,
    track_history_samples=0,
    track_future_samples=4,
    speed_scale_lower=1.0,
    speed_scale_upper=1.0,
    step_configurations=(StepConfig(3, 1.0, 2.0),),
    max_predictions=6,
)
CONFIG_T_VELOCITY = MotionMetricsConfig(
    track_steps_per_second=10,
    prediction_steps_per_second=10,
    track_history_samples=0,
    track_future_samples=4,
    speed_lower_bound=1.0,
    speed_upper_bound=3.0,
    speed_scale_lower=0.5,
    speed_scale_upper=1.0,
    step_configurations=(StepConfig(3, 1.0, 2.0),),
    max_predictions=6,
)

A1 = np.array([[4, 4], [6, 6], [8, 8], [10, 10]], dtype=np.float64)
A2 = np.array([[-2, 0], [-3, 0], [-4, 0], [-5, 0]], dtype=np.float64)


def spec_scenario(id2_speed_x: float = -10.0, stationary_id1: bool = False, id2_type: int = 1):
    """The §13.1 two-agent scenario in its op-test form (box 1×1, velocity at every step)."""
    states = np.zeros((2, 5, 7))
    for t in range(5):
        states[0, t] = [2 + 2 * t, 2 + 2 * t, 1, 1, 0.78539816, 20, 20]
        states[1, t] = [-1 - t, 0, 1, 1, 3.14159, id2_speed_x, 0]
    if stationary_id1:
        states[0, :, [0, 1, 5, 6]] = 0.0
    return dict(
        states=states,
        valid=np.ones((2, 5), bool),
        object_id=np.array([1, 2]),
        object_type=np.array([1, id2_type]),
        scenario_offsets=np.array([0, 2]),
        scenario_id=("test",),
    )


def joint_predictions(modes: list[tuple[float, np.ndarray, np.ndarray]], agent_rows=(0, 1)):
    """One joint MultimodalPrediction; modes = [(confidence, id-1 points, id-2 points)]."""
    traj = np.stack([np.stack([m[1], m[2]]) for m in modes])[None]  # (1, K, 2, 4, 2)
    if tuple(agent_rows) == (1, 0):
        traj = traj[:, :, ::-1]
    scores = np.array([[m[0] for m in modes]])
    return dict(trajectories=traj, scores=scores, track_index=np.array([agent_rows]))


def with_last(points: np.ndarray, last) -> np.ndarray:
    out = points.copy()
    out[-1] = last
    return out


def spec_mr_map_cases():
    """(name, gt kwargs, prediction kwargs, expected MR, expected mAP) of the §13.1 table."""
    a2_lat = A2.copy()
    a2_lat[:, 1] = 1.01
    a2_lon = with_last(A2, (-7.01, 0))
    s = spec_scenario()
    return [
        ("NoMisses", s, joint_predictions([(0.5, A1, A2)]), 0.0, 1.0),
        ("NoMisses2", s, joint_predictions([(0.5, A1, A2)], agent_rows=(1, 0)), 0.0, 1.0),
        ("Lateral_2", s, joint_predictions([(0.5, A1, a2_lat)]), 1.0, 0.0),
        ("Lateral_1", s, joint_predictions([(0.5, with_last(A1, (9.292, 10.708)), A2)]), 1.0, 0.0),
        (
            "NoMissLateral_2",
            s,
            joint_predictions([(0.8, with_last(A1, (9.294, 10.706)), A2), (0.5, A1, A2)]),
            0.0,
            1.0,
        ),
        ("Longitudinal_2", s, joint_predictions([(0.5, A1, a2_lon)]), 1.0, 0.0),
        ("Longitudinal_1", s, joint_predictions([(0.5, with_last(A1, (11.415, 11.415)), A2)]), 1.0, 0.0),
        (
            "NoMissLongitudinal_1",
            s,
            joint_predictions([(0.5, with_last(A1, (11.414, 11.414)), A2)]),
            0.0,
            1.0,
        ),
        ("TwoJointPredictionsNoMiss", s, joint_predictions([(0.8, A1, a2_lon), (0.5, A1, A2)]), 0.0, 0.5),
        (
            "TwoJointPredictionsMiss",
            s,
            joint_predictions([(0.8, A1, a2_lon), (0.5, with_last(A1, (14, 14)), A2)]),
            1.0,
            0.0,
        ),
    ]


def spec_velocity_cases():
    """(name, gt kwargs, prediction kwargs, expected MR) of the §13.1 velocity-scaling tests."""
    cases = []
    for kind, last in (("Lateral", (-5, 0.75)), ("Longitudinal", (-6.5, 0))):
        pred = joint_predictions([(0.5, A1, with_last(A2, last))])
        for speed, mr in ((-10.0, 0.0), (0.0, 1.0), (1.9999, 1.0), (2.001, 0.0)):
            cases.append((f"{kind}_speed{speed}", spec_scenario(id2_speed_x=speed), pred, mr))
    return cases


def spec_min_ade_predictions(id2_j1_y=(2, 3, 4, 5)):
    j1_a = np.array([[4, 0], [6, 0], [8, 0], [10, 0]], dtype=float)
    j1_b = np.stack([np.zeros(4), np.asarray(id2_j1_y, float)], axis=1)
    j2_a = np.array([[14, 0], [16, 0], [18, 0], [20, 0]], dtype=float)
    j2_b = np.stack([np.zeros(4), np.array([22, 23, 24, 25], float)], axis=1)
    return joint_predictions([(0.5, j1_a, j1_b), (0.5, j2_a, j2_b)])


def build(gt_kwargs: dict, pred_kwargs: dict) -> tuple[GroundTruth, Predictions]:
    return GroundTruth(**gt_kwargs), Predictions(**pred_kwargs)


def concat_cases(cases: list[tuple[dict, dict]]) -> tuple[GroundTruth, Predictions]:
    """Pool several (gt kwargs, prediction kwargs) single-scenario cases, renaming scenarios."""
    states, valid, ids, types, offsets, names = [], [], [], [], [0], []
    traj, scores, rows, modes = [], [], [], []
    for i, (g, p) in enumerate(cases):
        base = offsets[-1]
        states.append(g["states"])
        valid.append(g["valid"])
        ids.append(g["object_id"])
        types.append(g["object_type"])
        offsets.append(base + len(g["object_id"]))
        names.append(f"case{i}")
        traj.append(p["trajectories"])
        scores.append(p["scores"])
        rows.append(np.asarray(p["track_index"]) + base)
        modes.append(p.get("num_modes", np.full(len(p["scores"]), np.shape(p["scores"])[1])))
    gt = GroundTruth(
        np.concatenate(states),
        np.concatenate(valid),
        np.concatenate(ids),
        np.concatenate(types),
        np.array(offsets),
        tuple(names),
    )
    preds = Predictions(
        np.concatenate(traj), np.concatenate(scores), np.concatenate(rows), np.concatenate(modes)
    )
    return gt, preds


# ------------------------------------------------------------------ random realistic scenarios
_SIZES = {1: (4.5, 2.0), 2: (0.8, 0.8), 3: (1.8, 0.7), 4: (1.0, 1.0)}
_SPEEDS = {1: 14.0, 2: 1.5, 3: 6.0, 4: 1.0}


def random_scenarios(
    rng: np.random.Generator,
    num_scenarios: int,
    *,
    tracks: tuple[int, int] = (4, 16),
    max_predicted: int = 8,
    joint: bool = False,
    k: int = 6,
    area_m: float = 40.0,
    score_decimals: int | None = None,
    invalid_fill: float = 0.0,
    dropout: float = 0.05,
    late_start: float = 0.15,
    heading_center: float | None = None,
    motion_p: tuple[float, float, float, float, float] = (0.4, 0.25, 0.1, 0.1, 0.15),
    invalid_at_measurement: float = 0.0,
    float32: bool = True,
    config: MotionMetricsConfig | None = None,
) -> tuple[GroundTruth, Predictions]:
    """Scenes of vehicles, pedestrians and cyclists with turns, U-turns, stops and dropouts; 6 noisy modes."""
    cfg = config or MotionMetricsConfig()
    s_len, h, r, p = cfg.num_track_steps, cfg.current_index, cfg.step_ratio, cfg.num_prediction_steps
    dt = 1.0 / cfg.track_steps_per_second
    all_states, all_valid, all_ids, all_types, offsets = [], [], [], [], [0]
    traj_list, score_list, row_list = [], [], []
    for _ in range(num_scenarios):
        n_tracks = int(rng.integers(tracks[0], tracks[1] + 1))
        types = rng.choice([1, 1, 1, 2, 2, 3, 4], size=n_tracks)
        states = np.zeros((n_tracks, s_len, 7))
        valid = np.ones((n_tracks, s_len), bool)
        for a in range(n_tracks):
            t = int(types[a])
            motion = rng.choice(["straight", "turn", "uturn", "stop", "stationary"], p=list(motion_p))
            speed = 0.0 if motion == "stationary" else rng.uniform(0.2, 1.0) * _SPEEDS[t]
            yaw_rate = {
                "turn": rng.choice([-1, 1]) * rng.uniform(0.1, 0.35),
                "uturn": rng.choice([-1, 1]) * rng.uniform(0.4, 0.6),
            }.get(motion, rng.normal(0, 0.01))
            heading = (
                rng.uniform(-np.pi, np.pi) if heading_center is None else heading_center + rng.normal(0, 0.05)
            )
            x, y = rng.uniform(-area_m / 2, area_m / 2, size=2)
            length, width = np.array(_SIZES[t]) * rng.uniform(0.85, 1.15)
            for step in range(s_len):
                if motion == "stop" and step > h + 20:
                    speed = max(0.0, speed - 0.5)
                states[a, step] = [
                    x,
                    y,
                    length,
                    width,
                    np.arctan2(np.sin(heading), np.cos(heading)),
                    speed * np.cos(heading),
                    speed * np.sin(heading),
                ]
                x += speed * np.cos(heading) * dt
                y += speed * np.sin(heading) * dt
                heading += yaw_rate * dt
            states[a, :, :2] += rng.normal(0, 0.02, size=(s_len, 2))
            if rng.random() < late_start:  # appears late: some after the current step
                valid[a, : int(rng.integers(1, s_len - 5))] = False
            if rng.random() < 0.15:  # disappears early
                valid[a, int(rng.integers(h + 1, s_len)) :] = False
            valid[a] &= rng.random(s_len) > dropout
            for sc in cfg.step_configurations:  # GT invalid exactly at a measurement step
                if rng.random() < invalid_at_measurement:
                    valid[a, cfg.track_index(sc.measurement_step)] = False
        states[~valid] = invalid_fill
        ids = rng.choice(np.arange(1000, 5000), size=n_tracks, replace=False)
        cand = np.flatnonzero(valid[:, h])
        if joint:
            if cand.size < 2:
                continue
            units = [rng.choice(cand, size=2, replace=False)]
        else:
            if cand.size == 0:
                continue
            units = [[c] for c in rng.choice(cand, size=min(cand.size, max_predicted), replace=False)]
        base = offsets[-1]
        for unit in units:
            n_agents = len(unit)
            tr = np.zeros((k, n_agents, p, 2))
            for a, row in enumerate(unit):
                future = states[row, [cfg.track_index(i) for i in range(p)], :2].copy()
                fut_valid = valid[row, [cfg.track_index(i) for i in range(p)]]
                # Fill invalid future GT (padding) with constant-velocity extrapolation.
                cv = states[row, h, :2] + states[row, h, 5:7] * (np.arange(1, p + 1) * r * dt)[:, None]
                future[~fut_valid] = cv[~fut_valid]
                for kk in range(k):
                    noise = rng.choice([0.2, 1.0, 3.0, 6.0])
                    drift = rng.normal(0, noise, size=2) * np.linspace(0, 1, p)[:, None] * 2
                    tr[kk, a] = future + drift + rng.normal(0, noise * 0.2, size=(p, 2))
                    if rng.random() < 0.2:
                        tr[kk, a] = cv + rng.normal(0, 0.3, size=(p, 2))
            sc = rng.random(k)
            if score_decimals is not None:
                sc = np.round(sc, score_decimals)
            traj_list.append(tr)
            score_list.append(sc)
            row_list.append(np.asarray(unit) + base)
        all_states.append(states)
        all_valid.append(valid)
        all_ids.append(ids)
        all_types.append(types)
        offsets.append(base + n_tracks)
    dtype = np.float32 if float32 else np.float64
    gt = GroundTruth(
        np.concatenate(all_states).astype(dtype),
        np.concatenate(all_valid),
        np.concatenate(all_ids),
        np.concatenate(all_types),
        np.array(offsets),
    )
    preds = Predictions(np.stack(traj_list).astype(dtype), np.stack(score_list), np.stack(row_list))
    return gt, preds
