#!/usr/bin/env bash
# Runs the Python reference peer in its own venv (created on first use with pip).
# Usage: run-python.sh PARAMS.json INPUTS.csv OUT.json
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${LEASH_PY_VENV:-$here/.venv}"
if ! command -v python3 >/dev/null 2>&1; then
  echo "python3 not found: skipping the Python reference peer" >&2
  exit 3
fi
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q --disable-pip-version-check "cvxpy>=1.5" clarabel numpy
fi
exec "$venv/bin/python" "$here/cvxpy_ref.py" "$@"
