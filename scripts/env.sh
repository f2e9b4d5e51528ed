# Sourced by the set-up scripts: creates or reuses .venv with the pinned dependencies and sets
# the environment every ROS process here needs (ament index, loopback-only DDS).
# Usage: . scripts/env.sh [requirements file]
FLOWER_SEG_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
FLOWER_SEG_VENV="${FLOWER_SEG_VENV:-$FLOWER_SEG_ROOT/.venv}"
_requirements="${1:-$FLOWER_SEG_ROOT/requirements.txt}"

if [ ! -x "$FLOWER_SEG_VENV/bin/python" ]; then
  echo "[setup] creating virtual environment $FLOWER_SEG_VENV"
  python3 -m venv "$FLOWER_SEG_VENV" || return 1
fi
# Reinstall only when the requirements changed since the last successful install.
_stamp="$FLOWER_SEG_VENV/.installed-$(basename "$_requirements")"
_hash="$(cat "$FLOWER_SEG_ROOT"/requirements*.txt "$FLOWER_SEG_ROOT/setup.py" | sha256sum | cut -d' ' -f1)"
if [ ! -f "$_stamp" ] || [ "$(cat "$_stamp")" != "$_hash" ]; then
  echo "[setup] installing pinned dependencies from $(basename "$_requirements")"
  "$FLOWER_SEG_VENV/bin/python" -m pip install -q --upgrade pip || return 1
  "$FLOWER_SEG_VENV/bin/python" -m pip install -q -r "$_requirements" || return 1
  "$FLOWER_SEG_VENV/bin/python" -m pip install -q --no-deps --no-build-isolation -e "$FLOWER_SEG_ROOT" \
    || return 1
  echo "$_hash" > "$_stamp"
fi
# The tests drive the node with the real ROS 2 command line (ros2 run/launch/topic/param,
# launch_testing). PyPI has no ros2cli or launch, so with the test requirements they are
# installed into the venv from shared/ros/ros2cli-jazzy (beside or inside the checkout, or
# $FLOWER_SEG_SHARED), once per version of the installer. Without it, a ros2 on PATH (a system
# ROS 2) is used; with neither, those tests are skipped with the reason.
if [ "$(basename "$_requirements")" = requirements-dev.txt ]; then
  _ros2cli=""
  for _shared in "${FLOWER_SEG_SHARED:-}" "$FLOWER_SEG_ROOT/shared" "$FLOWER_SEG_ROOT/../shared"; do
    if [ -n "$_shared" ] && [ -x "$_shared/ros/ros2cli-jazzy/install.sh" ]; then
      _ros2cli="$_shared/ros/ros2cli-jazzy"
      break
    fi
  done
  if [ -n "$_ros2cli" ]; then
    _cli_stamp="$FLOWER_SEG_VENV/.installed-ros2cli"
    _cli_hash="$(cat "$_ros2cli/install.sh" "$_ros2cli/SOURCES.txt" | sha256sum | cut -d' ' -f1)"
    if [ ! -x "$FLOWER_SEG_VENV/bin/ros2" ] || [ ! -f "$_cli_stamp" ] \
        || [ "$(cat "$_cli_stamp")" != "$_cli_hash" ]; then
      echo "[setup] installing the ROS 2 command line (ros2, launch) from $_ros2cli"
      "$_ros2cli/install.sh" "$FLOWER_SEG_VENV" > "$FLOWER_SEG_VENV/ros2cli-install.log" 2>&1 \
        || { tail -20 "$FLOWER_SEG_VENV/ros2cli-install.log" >&2; return 1; }
      echo "$_cli_hash" > "$_cli_stamp"
    fi
  elif [ ! -x "$FLOWER_SEG_VENV/bin/ros2" ] && ! command -v ros2 > /dev/null; then
    echo "[setup] no shared/ros/ros2cli-jazzy and no ros2 on PATH: the ros2 CLI tests skip"
  fi
fi
. "$FLOWER_SEG_VENV/bin/activate"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export FASTRTPS_DEFAULT_PROFILES_FILE="$FLOWER_SEG_ROOT/config/fastdds_loopback.xml"
unset ROS_AUTOMATIC_DISCOVERY_RANGE
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
# torch's OpenMP threads spin while waiting by default; with the node, the tests and a player
# sharing two cores that made each network pass 3-10x slower. Passive waiting costs little alone.
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
