#!/usr/bin/env bash
# Runs the whole test suite (unit, ROS-over-loopback, lint, colcon build check).
# Creates or reuses .venv with the pinned dependencies first.
set -eo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh requirements-dev.txt
python -m pytest -q "$@"
