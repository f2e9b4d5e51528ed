#!/usr/bin/env bash
# The main command: the segmenter node and the image player on the bundled sample frames, over
# loopback-only DDS on a domain of its own. Prints each processed frame's size, bloom count and
# latency, saves masks and overlays, then stops everything.
#
# Usage: scripts/demo.sh [OUT_DIR] [FRAMES]        (defaults: ./demo_out, 4)
# The bundled frames, played in name order (flower_seg_ros/data/samples/CREDITS.md): three
# synthetic 2704x1520 vehicle frames, then one real 858x1151 photograph (the FruitCount tile
# Tree_9_East_a, held out of all training); the default FRAMES=4 is one pass over them.
# Environment: DEMO_IMAGES (image folder, default: bundled samples), DEMO_MODEL (weights file,
#   default: shipped), DEMO_RATE (player Hz, default 0.5), DEMO_DOMAIN_ID (default 43),
#   DEMO_TIMEOUT (s, default 600).
# Creates or reuses .venv with the pinned dependencies first (scripts/env.sh).
set -eo pipefail
cd "$(dirname "$0")/.."
out="${1:-demo_out}"
frames="${2:-4}"
export ROS_DOMAIN_ID="${DEMO_DOMAIN_ID:-43}"
. scripts/env.sh "$PWD/requirements.txt"
export ROS_DOMAIN_ID="${DEMO_DOMAIN_ID:-43}"
mkdir -p "$out/logs"
out="$(cd "$out" && pwd)"

pids=()
cleanup() {
  # SIGINT first (clean shutdown), SIGKILL for anything still there after 5 s.
  for pid in "${pids[@]}"; do kill -INT "$pid" 2>/dev/null || true; done
  for _ in $(seq 50); do
    alive=0
    for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.1
  done
  for pid in "${pids[@]}"; do kill -KILL "$pid" 2>/dev/null || true; done
  wait 2>/dev/null || true
  pids=()
}
trap 'cleanup; exit 130' INT TERM
trap 'cleanup' EXIT

echo "[demo] ROS_DOMAIN_ID=$ROS_DOMAIN_ID, loopback DDS ($FASTRTPS_DEFAULT_PROFILES_FILE)"
echo "[demo] output: $out (node logs in $out/logs)"
# The player and the recorder run at a lower priority: they share the two cores with the node
# (the recorder encodes a 2704x1520 overlay PNG per frame), and the latency printed should be
# the node's, as flower-seg bench-node measures it, not theirs.
nice -n 10 python -m flower_seg_ros.recorder --out "$out" --frames "$frames" \
  --timeout "${DEMO_TIMEOUT:-600}" &
recorder=$!
pids+=("$recorder")
segmenter_args=(--params-file config/segmenter.yaml)
if [ -n "${DEMO_MODEL:-}" ]; then segmenter_args+=(-p "model_path:=$DEMO_MODEL"); fi
segmenter --ros-args "${segmenter_args[@]}" >"$out/logs/segmenter.log" 2>&1 &
segmenter_pid=$!
pids+=("$segmenter_pid")
player_args=(-p "rate:=${DEMO_RATE:-0.5}" -p wait_for_subscribers:=true -p loop:=true)
if [ -n "${DEMO_IMAGES:-}" ]; then player_args+=(-p "path:=$DEMO_IMAGES"); fi
nice -n 10 image_player --ros-args "${player_args[@]}" >"$out/logs/image_player.log" 2>&1 &
player_pid=$!
pids+=("$player_pid")
echo "[demo] segmenter loading the network; frames start once it subscribes ..."

# Wait for the recorder; stop early if the segmenter or the player dies.
status=0
while kill -0 "$recorder" 2>/dev/null; do
  for name in segmenter image_player; do
    pid="$segmenter_pid"; [ "$name" = image_player ] && pid="$player_pid"
    if ! kill -0 "$pid" 2>/dev/null; then
      echo "[demo] $name exited early:" >&2
      tail -n 20 "$out/logs/$name.log" >&2
      status=1
    fi
  done
  [ "$status" = 0 ] || break
  sleep 0.2
done
if [ "$status" = 0 ]; then
  wait "$recorder" || status=$?
fi
cleanup
trap - EXIT
if [ "$status" = 0 ]; then
  echo "[demo] done: $frames frames; masks and overlays in $out"
fi
exit "$status"
