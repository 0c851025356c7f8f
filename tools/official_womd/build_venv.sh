#!/usr/bin/env bash
# Build the venv holding the official WOMD metrics op (waymo-open-dataset 1.6.7 on TF 2.13).
# Usage: tools/official_womd/build_venv.sh [VENV_PATH]   (default: .cache/womd-official-venv)
# Idempotent: an existing venv whose op already imports is left alone. Linux x86_64 only.
set -euo pipefail

VENV="${1:-.cache/womd-official-venv}"
PY="${PYTHON:-python3.11}"

fail() { echo "build_venv.sh: $*" >&2; exit 1; }

check() {
  "$VENV/bin/python" -c "from waymo_open_dataset.metrics.ops import py_metrics_ops; \
from waymo_open_dataset.protos import motion_metrics_pb2" >/dev/null 2>&1
}

if [[ -x "$VENV/bin/python" ]] && check; then
  echo "official WOMD venv ready: $VENV"
  exit 0
fi

[[ "$(uname -s)-$(uname -m)" == "Linux-x86_64" ]] || fail "the waymo-open-dataset wheel exists only for Linux x86_64"
command -v "$PY" >/dev/null 2>&1 || fail "$PY not found (set PYTHON=/path/to/python3.11)"
"$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || fail "$PY is not Python 3.11"

"$PY" -m venv "$VENV" || fail "could not create venv at $VENV"
PIP=("$VENV/bin/python" -m pip install --disable-pip-version-check -q)
"${PIP[@]}" "tensorflow==2.13.1" "numpy==1.23.5" || fail "pip install tensorflow==2.13.1 numpy==1.23.5 failed"
# --no-deps: the wheel pins many unrelated packages (jax, dask, pandas...) that the op does not need.
"${PIP[@]}" --no-deps "waymo-open-dataset-tf-2-12-0==1.6.7" || fail "pip install waymo-open-dataset-tf-2-12-0==1.6.7 failed"
"${PIP[@]}" immutabledict absl-py || fail "pip install immutabledict absl-py failed"

check || fail "venv built but the official op does not import; see: $VENV/bin/python -c 'from waymo_open_dataset.metrics.ops import py_metrics_ops'"
echo "official WOMD venv ready: $VENV"
