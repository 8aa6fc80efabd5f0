#!/usr/bin/env bash
# The prepared device run: build, run the GPU parity suite, then measure
#  * evidence evaluations/s against batch size (1 to 100,000) for TC at
#    n_theta = 202 and 402 and OBF with 8 functions per side, on every wgpu
#    adapter with SHADER_F64 and on the CPU backend, in the same run;
#  * the time of the square-root statistics for 10 trials x 100,000 samples
#    at n_theta = 402 on each backend (with the Gram error against the CPU);
#  * evaluations/s with gradients for TC (OUT_DIR/gradients/);
#  * the default tune of the printer's first trial with --backend gpu and
#    --backend cpu, and their log evidences (OUT_DIR/tune_agreement.txt).
#
#   experiments/gpu/run.sh [OUT_DIR] [extra options of the example ...]
#
# OUT_DIR (default experiments/gpu/out) receives parity.log, devices.txt,
# throughput.csv, throughput.md (evaluations/s and the statistics table),
# throughput.png and statistics.csv. Extra options go to the program, e.g.
#   experiments/gpu/run.sh out --budget-s 20 --max-point-s 120
#   experiments/gpu/run.sh out --adapter nvidia --stats-samples 20000
# (`target/release/examples/gpu_throughput --help` lists them).
# Set SKIP_PARITY=1 to leave out the parity suite.
set -euo pipefail
cd "$(dirname "$0")/../.."
out="${1:-experiments/gpu/out}"
[ $# -gt 0 ] && shift
mkdir -p "$out"
# wgpu's Vulkan loader complains without a runtime directory (headless machines, containers).
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
  XDG_RUNTIME_DIR="$(mktemp -d)"
  export XDG_RUNTIME_DIR
fi
# Use all cores for the CPU backend unless the caller chose otherwise.
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-$(nproc)}"
echo "== build"
cargo build --release --bin kilc-tune --example gpu_throughput
echo "== adapters"
target/release/kilc-tune devices | tee "$out/devices.txt" || true
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>/dev/null | tee -a "$out/devices.txt" || true
if [ "${SKIP_PARITY:-0}" != 1 ]; then
  echo "== parity suite (GPU against the CPU reference)"
  # KILC_REQUIRE_GPU=1: a missing adapter or missing SHADER_F64 fails instead of skipping.
  KILC_REQUIRE_GPU=1 cargo test --release --test gpu --test gpu_statistics --test gpu_lifted --test gpu_cli 2>&1 | tee "$out/parity.log"
fi
echo "== throughput and statistics timing"
target/release/examples/gpu_throughput --out "$out" --budget-s 20 --max-point-s 120 "$@"
echo "== throughput with gradients (TC; stage 2, the order search and the Hessians ask for these)"
target/release/examples/gpu_throughput --out "$out/gradients" --gradients --families tc --stats-trials 0 --budget-s 20 --max-point-s 120 "$@"
echo "== tune on the printer's first trial, default space: --backend gpu against --backend cpu"
# The issue's end-to-end check (the same optimum to 1e-9); lavapipe is far too slow for it.
target/release/kilc-tune demo --no-plots --out "$out/demo" > "$out/demo.log" 2>&1
trial="$out/demo/nominal/kilc-tuned/trial_01.csv"
for b in cpu gpu; do
  target/release/kilc-tune tune --no-plots --backend "$b" --model experiments/printer/model.toml \
    --data "$trial" --out "$out/tune-$b" 2>&1 | tee "$out/tune-$b.log"
done
le() { grep -o '"log_evidence": *[-0-9.e+]*' "$1/best.json" | head -1 | sed 's/.*: *//'; }
awk -v a="$(le "$out/tune-cpu")" -v b="$(le "$out/tune-gpu")" 'BEGIN {
  d = a - b; if (d < 0) d = -d; r = d / (a < 0 ? -a : a);
  printf "log evidence: cpu %.9f, gpu %.9f, relative difference %.2e (target 1e-9)\n", a, b, r }' | tee "$out/tune_agreement.txt"
echo "== wrote $out"
