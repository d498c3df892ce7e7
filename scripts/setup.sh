#!/usr/bin/env bash
# Create (or refresh) the project's virtual environment in .venv and install the
# package with its test extra, pinned by constraints.txt. Idempotent: a second run
# only re-checks what is installed. Needs only python3 (3.10+) and PyPI.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.quad_flight_installed
want="$(cat setup.py constraints.txt | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip
  .venv/bin/python -m pip install --quiet --disable-pip-version-check \
    -c constraints.txt -e '.[test]'
  echo "$want" > "$stamp"
fi
# Compile the numba kernels now (cached on disk), not in the first node started.
.venv/bin/python -m quad_mission.warm
