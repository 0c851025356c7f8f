"""Call tools/av2_official/run_av2.py inside the av2 venv on a batch of jobs (one subprocess per batch)."""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
SCRIPT = REPO_ROOT / "tools" / "av2_official" / "run_av2.py"
DEFAULT_VENV = ".cache/av2-venv"
SKIP_REASON = ("av2 venv not found at $KEMP_AV2_VENV (default .cache/av2-venv); build it with "
               "tools/av2_official/build_venv.sh")


def av2_python() -> Path | None:
    """The av2 venv's python, from $KEMP_AV2_VENV (relative to the repo root), or None."""
    venv = Path(os.environ.get("KEMP_AV2_VENV", DEFAULT_VENV))
    if not venv.is_absolute():
        venv = REPO_ROOT / venv
    python = venv / "bin" / "python"
    return python if python.exists() else None


def run_av2(jobs: list[dict], timeout_s: float = 300) -> dict[str, dict]:
    """Run the jobs in order in one subprocess; {job name: result} (a failed job's result is {"error": ...})."""
    python = av2_python()
    if python is None:
        raise FileNotFoundError(SKIP_REASON)
    with tempfile.TemporaryDirectory() as tmp:
        jobs_path, out = Path(tmp, "jobs.json"), Path(tmp, "out.json")
        jobs_path.write_text(json.dumps({"jobs": jobs}))
        proc = subprocess.run([str(python), str(SCRIPT), str(jobs_path), str(out)], capture_output=True, text=True,
                              timeout=timeout_s, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"run_av2.py failed ({proc.returncode}): {proc.stderr[-2000:]}")
        return json.loads(out.read_text())
