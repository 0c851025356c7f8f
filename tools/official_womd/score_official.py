"""The usual official WOMD scoring path, whole process (runs INSIDE the official venv).

    python score_official.py --submission SUB.tar.gz --output OUT.json SCENARIO_FILE...
    python score_official.py --cases CASES.json --output OUT.json

CASES.json maps case names to {"submission": path, "scenarios": [paths]}; OUT.json then maps each name to
its result (one process, so TensorFlow is imported once).

What a researcher without kemp does: read the scenario TFRecords with tf.data, parse each record with the
official `scenario_pb2.Scenario`, read the predictions with the official `motion_submission_pb2`, build the
op's dense tensors (one batch row per scenario, every track, padded to the largest scenario), and call
`py_metrics_ops.motion_metrics` once over everything (the tutorial's `MotionMetrics.result()`: one global
call, so mAP pools all samples). The challenge config is the tutorial's `_default_metrics_config`.

OUT.json: the op's five vectors, the breakdown names, phase timings (s) and this process's peak RSS (MB).
Used by bench/bench_womd_score.py and tests/metrics/score/test_parity_score.py.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tarfile
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

CHALLENGE_CONFIG = """
track_steps_per_second: 10
prediction_steps_per_second: 2
track_history_samples: 10
track_future_samples: 80
speed_lower_bound: 1.4
speed_upper_bound: 11.0
speed_scale_lower: 0.5
speed_scale_upper: 1.0
step_configurations { measurement_step: 5 lateral_miss_threshold: 1.0 longitudinal_miss_threshold: 2.0 }
step_configurations { measurement_step: 9 lateral_miss_threshold: 1.8 longitudinal_miss_threshold: 3.6 }
step_configurations { measurement_step: 15 lateral_miss_threshold: 3.0 longitudinal_miss_threshold: 6.0 }
max_predictions: 6
"""
OUTPUT_NAMES = ("min_ade", "min_fde", "miss_rate", "overlap_rate", "mean_average_precision")


def read_submission(path: str, motion_submission_pb2) -> tuple[int, dict]:
    """{scenario_id: [(object ids, [(confidence, [(x list, y list) per object])])]} from a .tar.gz or a file."""
    def payloads():
        if tarfile.is_tarfile(path):
            with tarfile.open(path, "r:*") as tar:
                for m in tar:
                    if m.isfile() and not os.path.basename(m.name).startswith("."):
                        yield tar.extractfile(m).read()
        else:
            with open(path, "rb") as f:
                yield f.read()

    preds: dict = {}
    kind = 0
    for data in payloads():
        sub = motion_submission_pb2.MotionChallengeSubmission.FromString(data)
        kind = sub.submission_type
        for sp in sub.scenario_predictions:
            units = []
            if sp.WhichOneof("prediction_set") == "single_predictions":
                for p in sp.single_predictions.predictions:
                    units.append(((p.object_id,), [(t.confidence, [(list(t.trajectory.center_x),
                                                                    list(t.trajectory.center_y))])
                                                   for t in p.trajectories]))
            else:
                jts = sp.joint_prediction.joint_trajectories
                ids = tuple(o.object_id for o in jts[0].trajectories)
                modes = []
                for jt in jts:
                    by_id = {o.object_id: o.trajectory for o in jt.trajectories}
                    modes.append((jt.confidence, [(list(by_id[i].center_x), list(by_id[i].center_y)) for i in ids]))
                units.append((ids, modes))
            preds[sp.scenario_id] = units
    return kind, preds


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--submission")
    parser.add_argument("--cases")
    parser.add_argument("--output", required=True)
    parser.add_argument("scenarios", nargs="*")
    args = parser.parse_args(argv)
    if args.cases:
        with open(args.cases) as f:
            cases = json.load(f)
        result = {name: score(c["submission"], c["scenarios"]) for name, c in cases.items()}
    else:
        if not args.submission or not args.scenarios:
            parser.error("give --submission and scenario files, or --cases")
        result = score(args.submission, args.scenarios)
    tmp = args.output + ".tmp"
    with open(tmp, "w") as f:
        json.dump(result, f)
    os.replace(tmp, args.output)
    return 0


def score(submission: str, scenario_files: list[str]) -> dict:
    t0 = time.perf_counter()
    import numpy as np
    import tensorflow as tf
    from google.protobuf import text_format
    from waymo_open_dataset.metrics.ops import py_metrics_ops
    from waymo_open_dataset.metrics.python import config_util_py as config_util
    from waymo_open_dataset.protos import motion_metrics_pb2, motion_submission_pb2, scenario_pb2

    config = motion_metrics_pb2.MotionMetricsConfig()
    text_format.Parse(CHALLENGE_CONFIG, config)
    timings = {"import": time.perf_counter() - t0}  # ~0 after the first case of --cases

    t = time.perf_counter()
    kind, preds = read_submission(submission, motion_submission_pb2)
    timings["read_submission"] = time.perf_counter() - t

    t = time.perf_counter()
    gt_states, gt_valid, gt_ids, gt_types, pred_rows, scenario_ids = [], [], [], [], [], []
    for raw in tf.data.TFRecordDataset(scenario_files):
        scenario = scenario_pb2.Scenario.FromString(raw.numpy())
        units = preds.get(scenario.scenario_id)
        if units is None:
            continue
        states = np.array([[(s.center_x, s.center_y, s.length, s.width, s.heading, s.velocity_x, s.velocity_y)
                            for s in tr.states] for tr in scenario.tracks], np.float32)
        valid = np.array([[s.valid for s in tr.states] for tr in scenario.tracks], bool)
        ids = [tr.id for tr in scenario.tracks]
        index_of = {i: n for n, i in enumerate(ids)}
        gt_states.append(states)
        gt_valid.append(valid)
        gt_ids.append(ids)
        gt_types.append([tr.object_type for tr in scenario.tracks])
        pred_rows.append([(tuple(index_of[i] for i in obj_ids), modes) for obj_ids, modes in units])
        scenario_ids.append(scenario.scenario_id)
    timings["read_scenarios"] = time.perf_counter() - t

    t = time.perf_counter()
    b = len(scenario_ids)
    a = max(len(x) for x in gt_ids)
    m = max(len(r) for r in pred_rows)
    k = max(len(modes) for r in pred_rows for _, modes in r)
    n = len(pred_rows[0][0][0])
    steps = gt_states[0].shape[1]
    p = config.track_future_samples * config.prediction_steps_per_second // config.track_steps_per_second
    gt = np.zeros((b, a, steps, 7), np.float32)
    gt_is_valid = np.zeros((b, a, steps), bool)
    object_id = np.zeros((b, a), np.int64)
    object_type = np.zeros((b, a), np.int64)
    traj = np.zeros((b, m, k, n, p, 2), np.float32)
    score = np.zeros((b, m, k), np.float32)
    gt_index = np.zeros((b, m, n), np.int64)
    gt_mask = np.zeros((b, m, n), bool)
    for s in range(b):
        na = len(gt_ids[s])
        gt[s, :na] = gt_states[s]
        gt_is_valid[s, :na] = gt_valid[s]
        object_id[s, :na] = gt_ids[s]
        object_id[s, na:] = -1 - np.arange(a - na)  # padding: all-invalid tracks with distinct ids
        object_type[s, :na] = gt_types[s]
        for u, (rows, modes) in enumerate(pred_rows[s]):
            if len(modes) != k:
                raise SystemExit(f"scenario {scenario_ids[s]}: {len(modes)} modes; the op needs {k} for every object")
            gt_index[s, u] = rows
            gt_mask[s, u] = True
            for j, (conf, xys) in enumerate(modes):
                score[s, u, j] = conf
                for ag, (x, y) in enumerate(xys):
                    traj[s, u, j, ag, :, 0] = x
                    traj[s, u, j, ag, :, 1] = y
    del gt_states, gt_valid, pred_rows, preds
    timings["build_tensors"] = time.perf_counter() - t

    t = time.perf_counter()
    out = py_metrics_ops.motion_metrics(
        prediction_trajectory=tf.constant(traj), prediction_score=tf.constant(score),
        ground_truth_trajectory=tf.constant(gt), ground_truth_is_valid=tf.constant(gt_is_valid),
        prediction_ground_truth_indices=tf.constant(gt_index),
        prediction_ground_truth_indices_mask=tf.constant(gt_mask),
        object_type=tf.constant(object_type), object_id=tf.constant(object_id),
        scenario_id=tf.constant(scenario_ids), config=config.SerializeToString(),
    )
    values = {name: [float(v) for v in o.numpy()] for name, o in zip(OUTPUT_NAMES, out, strict=True)}
    timings["op"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    return {
        **values,
        "names": list(config_util.get_breakdown_names_from_motion_config(config)),
        "submission_type": int(kind),
        "num_scenarios": b,
        "num_units": int(gt_mask[..., 0].sum()),
        "timings_s": timings,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
