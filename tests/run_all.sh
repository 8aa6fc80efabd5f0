#!/usr/bin/env bash
# The project's one test command: the Rust suite, then the Python package's suite.
#
#   bash tests/run_all.sh
#
# Step 1 builds the library alone without its default features (no wgpu, no
# plotters: `cargo tree` must list neither) and runs its unit tests and its
# integration tests but the six longest searches (corpus regressions, seed
# corpus, structure map, large data, nesting, tune optimum: 139 of the step's
# 169 test seconds in CI; they use neither feature and run in step 2).
# Step 2 is `cargo test --release --workspace`: the library's tests with its
# features, the CLI's (cli/tests/, which run the binary), and python/ (no
# Rust tests); it also builds target/release/kilc-tune, which the Python
# tests compare against (step 2 after step 1, so that this binary has every
# feature). `--workspace` resolves the dependencies' features together with
# python/'s, so step 3 reuses what step 2 compiled. Step 3 builds the
# extension with `pip install ./python` into a virtual environment
# (target/pyenv) in release, sharing this workspace's target/, and runs
# pytest on python/tests/ (parity with the CLI, error messages, GIL release,
# float32 and strided inputs, the Dask fleet example on 2 workers).
# KILC_SKIP_RUST=1 skips steps 1 and 2 (the binary must exist).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

if [ "${KILC_SKIP_RUST:-0}" != 1 ]; then
  lean=$(cargo tree -p kilc --no-default-features -e normal --prefix none | grep -E '^(wgpu|plotters) ' || true)
  if [ -n "$lean" ]; then
    echo "kilc without default features still depends on: $lean" >&2
    exit 1
  fi
  tests=()
  for f in tests/*.rs; do
    name=$(basename "$f" .rs)
    case "$name" in
      corpus_regressions | seed_corpus | structure_map | large_data | nesting | tune_optimum) ;;
      *) tests+=(--test "$name") ;;
    esac
  done
  cargo test --release -p kilc --no-default-features --lib "${tests[@]}"
  cargo test --release --workspace
fi

start=$(date +%s)
venv="$root/target/pyenv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
export CARGO_TARGET_DIR="$root/target"
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet ./python numpy pytest dask distributed matplotlib
built=$(date +%s)
echo "python: extension built and installed in $((built - start)) s"
export KILC_TUNE="$root/target/release/kilc-tune"
export MPLBACKEND=Agg
# Run from python/tests so that the installed package (not the source folder) is imported.
(cd python/tests && "$venv/bin/python" -m pytest -q -p no:cacheprovider .)
echo "python: build and tests took $(( $(date +%s) - start )) s"
