#!/usr/bin/env bash
# Build the venv holding the official Argoverse 2 API (av2, from PyPI) for the Argoverse parity tests.
# Usage: tools/av2_official/build_venv.sh [VENV_PATH]   (default: .cache/av2-venv)
# Idempotent: an existing venv whose av2 modules already import is left alone.
#
# av2 is installed with --no-deps: its wheel requires torch, kornia, opencv, av, polars, ... for the sensor
# datasets, none of which the motion-forecasting modules we compare against import. We add what those
# modules (eval/metrics.py, eval/submission.py, scenario_serialization.py, data_schema.py, map_api.py's
# typing) do import, pinned so that CI compares against the same code every run. h5py is there to read back
# the Argoverse 1 h5 submissions kemp writes.
set -euo pipefail

VENV="${1:-.cache/av2-venv}"
PY="${PYTHON:-python3.11}"

fail() { echo "build_venv.sh: $*" >&2; exit 1; }

check() {
  "$VENV/bin/python" -c "import av2.datasets.motion_forecasting.eval.metrics, \
av2.datasets.motion_forecasting.eval.submission, av2.datasets.motion_forecasting.scenario_serialization, h5py" \
    >/dev/null 2>&1
}

if [[ -x "$VENV/bin/python" ]] && check; then
  echo "av2 venv ready: $VENV"
  exit 0
fi

command -v "$PY" >/dev/null 2>&1 || fail "$PY not found (set PYTHON=/path/to/python3.11)"
"$PY" -c 'import sys; sys.exit(sys.version_info[:2] < (3, 9))' || fail "$PY is older than Python 3.9"

"$PY" -m venv "$VENV" || fail "could not create venv at $VENV"
PIP=("$VENV/bin/python" -m pip install --disable-pip-version-check -q)
"${PIP[@]}" "numpy==2.2.6" "pandas==2.2.3" "pyarrow==19.0.1" "universal-pathlib==0.2.6" "h5py==3.13.0" \
  || fail "pip install of av2's motion-forecasting dependencies failed"
"${PIP[@]}" --no-deps "av2==0.3.6" || fail "pip install av2==0.3.6 failed"

check || fail "venv built but av2 does not import; see: $VENV/bin/python -c 'import av2.datasets.motion_forecasting.eval.submission'"
echo "av2 venv ready: $VENV"
