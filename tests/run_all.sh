#!/usr/bin/env bash
# The project's one test command: the Rust suite, then the Python package's suite.
#
#   bash tests/run_all.sh
#
# Step 1 is `cargo test --release --workspace`: the library's tests (python/
# has none in Rust); it also builds target/release/kilc-tune, which the Python
# tests compare against. `--workspace` resolves the dependencies' features
# together with python/'s, so step 2 reuses what step 1 compiled. Step 2 builds
# the extension with `pip install ./python` into a virtual environment
# (target/pyenv) in release, sharing this workspace's target/, and runs
# pytest on python/tests/ (parity with the CLI, error messages, GIL release,
# float32 and strided inputs, the Dask fleet example on 2 workers).
# KILC_SKIP_RUST=1 skips step 1 (the binary must exist).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

if [ "${KILC_SKIP_RUST:-0}" != 1 ]; then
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
