#!/usr/bin/env bash
# Set everything up and run the main job: the whole stack on the mock hardware.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
exec .venv/bin/tendon-arm demo "$@"
