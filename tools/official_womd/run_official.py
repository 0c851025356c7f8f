"""Run the official WOMD motion-metrics TF op on batches of cases (runs INSIDE the official venv).

Usage: python run_official.py INPUTS.npz CONFIGS.json OUTPUT.json

INPUTS.npz holds, for every case name C, the op's tensors as ``C/prediction_trajectory``, …,
``C/scenario_id`` (see kemp_metrics.womd.official.OP_INPUT_NAMES). CONFIGS.json maps each case name
to a `MotionMetricsConfig` proto as a JSON dict. OUTPUT.json maps each case name to the op's five
output vectors {min_ade, min_fde, miss_rate, overlap_rate, mean_average_precision}, or {"error": msg}.
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

OUTPUT_NAMES = ("min_ade", "min_fde", "miss_rate", "overlap_rate", "mean_average_precision")


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print("usage: run_official.py INPUTS.npz CONFIGS.json OUTPUT.json", file=sys.stderr)
        return 2
    import numpy as np
    import tensorflow as tf
    from google.protobuf import json_format
    from waymo_open_dataset.metrics.ops import py_metrics_ops
    from waymo_open_dataset.protos import motion_metrics_pb2

    inputs_path, configs_path, output_path = argv
    with open(configs_path) as f:
        configs = json.load(f)
    data = np.load(inputs_path, allow_pickle=False)
    results = {}
    for case, config_dict in configs.items():
        config = motion_metrics_pb2.MotionMetricsConfig()
        json_format.ParseDict(config_dict, config)

        def t(name, dtype, case=case):
            return tf.constant(data[f"{case}/{name}"], dtype=dtype)

        try:
            out = py_metrics_ops.motion_metrics(
                prediction_trajectory=t("prediction_trajectory", tf.float32),
                prediction_score=t("prediction_score", tf.float32),
                ground_truth_trajectory=t("ground_truth_trajectory", tf.float32),
                ground_truth_is_valid=t("ground_truth_is_valid", tf.bool),
                prediction_ground_truth_indices=t("prediction_ground_truth_indices", tf.int64),
                prediction_ground_truth_indices_mask=t("prediction_ground_truth_indices_mask", tf.bool),
                object_type=t("object_type", tf.int64),
                object_id=t("object_id", tf.int64),
                scenario_id=tf.constant([str(s) for s in data[f"{case}/scenario_id"]]),
                config=config.SerializeToString(),
            )
            results[case] = {
                name: [float(v) for v in o.numpy()] for name, o in zip(OUTPUT_NAMES, out, strict=True)
            }
        except (tf.errors.OpError, ValueError) as exc:
            results[case] = {"error": str(exc).splitlines()[0]}
    tmp = output_path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(results, f)
    os.replace(tmp, output_path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
