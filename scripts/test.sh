#!/usr/bin/env bash
# Set everything up, then run the whole test suite (pytest under test/).
# Extra arguments go to pytest, e.g. scripts/test.sh -k frames
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
bash scripts/setup.sh
# Keep every DDS participant of the suite on loopback (tests also set their own
# ROS_DOMAIN_ID per process group).
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec .venv/bin/python -m pytest "$@"
