#!/usr/bin/env bash
# Runs the whole test suite (unit, ROS-over-loopback, browser, lint, colcon build check).
# Creates or reuses .venv with the pinned dependencies first, and installs the browser that the
# annotation page's tests drive (Debian's chromium + chromedriver) when it is missing.
set -eo pipefail
cd "$(dirname "$0")/.."
if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then
  ./scripts/install_browser.sh \
    || echo '[browser] chromium could not be installed: the browser tests will skip' >&2
fi
. scripts/env.sh requirements-dev.txt
python -m pytest -q "$@"
