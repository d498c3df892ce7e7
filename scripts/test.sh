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
# --durations: the 25 slowest tests are listed at the end, so a run that takes longer than
# the 12-minute budget shows where the time went.
exec .venv/bin/python -m pytest --durations=25 "$@"
