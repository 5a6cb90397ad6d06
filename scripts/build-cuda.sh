#!/usr/bin/env bash
# Builds srsv with the CUDA learner backend (`--features cuda`, target/cuda).
#
#   scripts/build-cuda.sh [cargo build options...]
#
# `cubecl-cuda` pulls `tracel-llvm-bundler`, whose build script downloads an LLVM bundle: the
# first cuda build needs internet access (later ones reuse its cache). When the build fails,
# this says so in one line after cargo's own output, pointing to docs/performance.md's "Backend" section.
set -uo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/cuda}"
if ! cargo build --release --features cuda "$@"; then
    echo "error: the --features cuda build failed; if the failing step is tracel-llvm-bundler's build script, it needs internet access once to download its LLVM bundle (docs/performance.md, section Backend)" >&2
    exit 1
fi
echo "built $CARGO_TARGET_DIR/release/srsv with the CUDA backend (train.device = \"gpu\")"
