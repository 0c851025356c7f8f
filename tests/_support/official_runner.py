"""Call tools/official_womd/run_official.py in the official venv on a batch of cases."""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from kemp_metrics.womd import GroundTruth, MotionMetricsConfig, Predictions
from kemp_metrics.womd.official import to_op_inputs

REPO_ROOT = Path(__file__).resolve().parents[2]
SCRIPT = REPO_ROOT / "tools" / "official_womd" / "run_official.py"
DEFAULT_VENV = ".cache/womd-official-venv"


def official_python() -> Path | None:
    """The official venv's python, from $KEMP_WOMD_OFFICIAL_VENV (relative to the repo root), or None."""
    venv = Path(os.environ.get("KEMP_WOMD_OFFICIAL_VENV", DEFAULT_VENV))
    if not venv.is_absolute():
        venv = REPO_ROOT / venv
    python = venv / "bin" / "python"
    return python if python.exists() else None


def run_official(
    cases: dict[str, tuple[GroundTruth, Predictions, MotionMetricsConfig]], timeout_s: float = 240
) -> dict[str, dict]:
    """Run the op once per case in one subprocess; returns {case: {output name: np.ndarray} | {"error"}}."""
    python = official_python()
    if python is None:
        raise FileNotFoundError("official WOMD venv not found")
    arrays, configs = {}, {}
    for name, (gt, preds, cfg) in cases.items():
        for key, value in to_op_inputs(gt, preds).items():
            arrays[f"{name}/{key}"] = value
        configs[name] = cfg.to_proto_dict()
    with tempfile.TemporaryDirectory() as tmp:
        inputs, config_path, output = Path(tmp, "in.npz"), Path(tmp, "config.json"), Path(tmp, "out.json")
        np.savez(inputs, **arrays)
        config_path.write_text(json.dumps(configs))
        proc = subprocess.run(
            [str(python), str(SCRIPT), str(inputs), str(config_path), str(output)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
        if proc.returncode != 0:
            raise RuntimeError(f"run_official.py failed ({proc.returncode}): {proc.stderr[-2000:]}")
        raw = json.loads(output.read_text())
    return {k: (v if "error" in v else {n: np.asarray(x) for n, x in v.items()}) for k, v in raw.items()}
