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
# ROS 2 Jazzy packages PyPI lacks come from shared/ros/NAME/install.sh (shared/ beside or
# inside the checkout, or $FLOWER_SEG_SHARED), installed into the venv once per version of the
# installer (the stamp .installed-STAMP hashes its install.sh and SOURCES.txt).
# _flower_seg_shared NAME: print the installer's folder, or fail when there is none.
_flower_seg_shared() {
  local shared
  for shared in "${FLOWER_SEG_SHARED:-}" "$FLOWER_SEG_ROOT/shared" "$FLOWER_SEG_ROOT/../shared"; do
    if [ -n "$shared" ] && [ -x "$shared/ros/$1/install.sh" ]; then
      echo "$shared/ros/$1"
      return 0
    fi
  done
  return 1
}
# _flower_seg_install DIR STAMP WHAT INSTALLED: run DIR/install.sh into the venv unless the stamp
# is current and the venv has the file INSTALLED; log to $FLOWER_SEG_VENV/STAMP-install.log.
_flower_seg_install() {
  local stamp="$FLOWER_SEG_VENV/.installed-$2" log="$FLOWER_SEG_VENV/$2-install.log" hash
  hash="$(cat "$1/install.sh" "$1/SOURCES.txt" | sha256sum | cut -d' ' -f1)"
  if [ -e "$FLOWER_SEG_VENV/$4" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$hash" ]; then
    return 0
  fi
  echo "[setup] installing $3 from $1"
  "$1/install.sh" "$FLOWER_SEG_VENV" > "$log" 2>&1 || { tail -20 "$log" >&2; return 1; }
  echo "$hash" > "$stamp"
}

# vision_msgs, tf2 (tf2_ros, tf2_geometry_msgs), image_geometry, diagnostic_updater and
# message_filters (shared/ros/mapping-jazzy), for every requirements file: the segmenter's
# detections topic and the bloom mapper need them. Without the installer, a system ROS 2 (its
# prefix on AMENT_PREFIX_PATH) provides them; with neither, say so.
if _mapping="$(_flower_seg_shared mapping-jazzy)"; then
  _flower_seg_install "$_mapping" mapping \
    "vision_msgs, tf2, image_geometry, diagnostic_updater, message_filters" \
    share/vision_msgs/package.xml || return 1
else
  _found=""
  for _prefix in ${AMENT_PREFIX_PATH//:/ } "$FLOWER_SEG_VENV"; do
    [ -f "$_prefix/share/vision_msgs/package.xml" ] && _found=1
  done
  [ -n "$_found" ] || echo "[setup] no shared/ros/mapping-jazzy and no ROS 2 with vision_msgs:" \
    "the segmenter's detections and the bloom mapper need vision_msgs, tf2 and image_geometry"
fi
# The tests drive the node with the real ROS 2 command line (ros2 run/launch/topic/param,
# launch_testing). PyPI has no ros2cli or launch, so with the test requirements they are
# installed from shared/ros/ros2cli-jazzy. Without it, a ros2 on PATH (a system ROS 2) is used;
# with neither, those tests are skipped with the reason.
if [ "$(basename "$_requirements")" = requirements-dev.txt ]; then
  if _ros2cli="$(_flower_seg_shared ros2cli-jazzy)"; then
    _flower_seg_install "$_ros2cli" ros2cli "the ROS 2 command line (ros2, launch)" bin/ros2 \
      || return 1
  elif [ ! -x "$FLOWER_SEG_VENV/bin/ros2" ] && ! command -v ros2 > /dev/null; then
    echo "[setup] no shared/ros/ros2cli-jazzy and no ros2 on PATH: the ros2 CLI tests skip"
  fi
fi
unset -f _flower_seg_shared _flower_seg_install
. "$FLOWER_SEG_VENV/bin/activate"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export FASTRTPS_DEFAULT_PROFILES_FILE="$FLOWER_SEG_ROOT/config/fastdds_loopback.xml"
unset ROS_AUTOMATIC_DISCOVERY_RANGE
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
# torch's OpenMP threads spin while waiting by default; with the node, the tests and a player
# sharing two cores that made each network pass 3-10x slower. Passive waiting costs little alone.
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
