#!/usr/bin/env bash
# The GPU figures in one short run, for the moment a CUDA machine is lent: frames/s of the
# pipeline at 2704x1520 on the GPU (network only, scores, end to end with the node's default
# refinement and with none), the same on the CPU of that machine for comparison, then the node
# itself with device:=cuda:0 over loopback DDS (receipt -> mask latency).
#
# Usage: scripts/gpu_bench.sh [DEVICE] [OUT_FILE]      (defaults: cuda:0, gpu_bench.txt)
# Environment: GPU_BENCH_FRAMES (timed frames per row, default 20), GPU_BENCH_DOMAIN_ID (ROS
#   domain of the node run, default 65), GPU_BENCH_NODE (0 skips the node run).
# Needs the CUDA build of torch==2.13.0 in the venv (README, "GPU users"); without a usable
# CUDA device it stops at once with the reason (exit status 2).
set -eo pipefail
cd "$(dirname "$0")/.."
device="${1:-cuda:0}"
out="${2:-gpu_bench.txt}"
frames="${GPU_BENCH_FRAMES:-20}"
. scripts/env.sh "$PWD/requirements.txt"
export ROS_DOMAIN_ID="${GPU_BENCH_DOMAIN_ID:-65}"

python - "$device" <<'EOF'
import sys
from flower_seg_ros.tools.bench_stream import check_device
try:
    check_device(sys.argv[1])
except ValueError as exc:
    print(f'gpu_bench: {exc}', file=sys.stderr)
    sys.exit(2)
EOF

{
  echo "# scripts/gpu_bench.sh $device, $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null || true
  echo
  echo "## flower-seg bench-stream --device $device --frames $frames --batch-size 16"
  flower-seg bench-stream --device "$device" --frames "$frames" --batch-size 16
  echo
  echo "## ... --refinement none (the network-side ceiling: no RGR / CRF on the CPU)"
  flower-seg bench-stream --device "$device" --frames "$frames" --batch-size 16 --refinement none
  echo
  echo "## ... --device cpu (same machine, for comparison)"
  flower-seg bench-stream --device cpu --frames 3 --warm-up 1
  if [ "${GPU_BENCH_NODE:-1}" != 0 ]; then
    echo
    echo "## flower-seg bench-node --param device:=$device (domain $ROS_DOMAIN_ID)"
    flower-seg bench-node --domain-id "$ROS_DOMAIN_ID" --param "device:=$device" \
      --latency-frames 10 --frames 300 --rate 30
  fi
} 2>&1 | tee "$out"
echo "gpu_bench: figures in $out"
