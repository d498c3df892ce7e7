#!/usr/bin/env bash
# Set everything up, then fly the default mission (or the one given as arguments).
# e.g. scripts/fly.sh --scenario circle --duration 20
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
bash scripts/setup.sh
exec .venv/bin/quad-flight "$@"
