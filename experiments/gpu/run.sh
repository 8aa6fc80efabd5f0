#!/usr/bin/env bash
# Evidence throughput against batch size on this machine: CPU backend and
# every wgpu adapter with SHADER_F64. Meant for a machine with a real GPU and
# a Vulkan driver (on NVIDIA the proprietary driver provides SHADER_F64).
#
#   experiments/gpu/run.sh [OUT_DIR] [extra options of the example ...]
#
# OUT_DIR defaults to experiments/gpu/out; it receives throughput.csv,
# throughput.md and throughput.png. Extra options go to the program, e.g.
#   experiments/gpu/run.sh out --budget-s 20 --max-point-s 120
#   experiments/gpu/run.sh out --adapter nvidia --no-cpu
# (`cargo run --release --example gpu_throughput -- --help` lists them).
set -euo pipefail
cd "$(dirname "$0")/../.."
out="${1:-experiments/gpu/out}"
[ $# -gt 0 ] && shift
# wgpu's Vulkan loader complains without a runtime directory (headless machines, containers).
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
  XDG_RUNTIME_DIR="$(mktemp -d)"
  export XDG_RUNTIME_DIR
fi
# Use all cores for the CPU backend unless the caller chose otherwise.
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-$(nproc)}"
echo "adapters:"
cargo run --release --quiet --bin kilc-tune -- devices || true
cargo build --release --example gpu_throughput
target/release/examples/gpu_throughput --out "$out" "$@"
