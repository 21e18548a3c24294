#!/usr/bin/env bash
# One-command setup: a virtual environment in .venv with graphmoglow and its test tools.
# torch is pinned to 2.13.0 (CPU build); see README "Dependencies".
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -d .venv ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
.venv/bin/python -m pip install -q -e ".[test]"
.venv/bin/graphmoglow --version
