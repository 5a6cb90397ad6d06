#!/usr/bin/env bash
# The GPU path on a software Vulkan device: installs Debian's Vulkan loader and lavapipe
# (mesa-vulkan-drivers) when absent, builds srsv with `--features wgpu` (its own target
# folder, so the default build is untouched) and runs the GPU tests on that device:
#   - Burn autodiff's loss and gradients on wgpu == the flex CPU engine's, every architecture x
#     value mode x action kind (crates/srsv-train/src/ppo.rs, gpu_losses_and_gradients_...);
#   - a 2-epoch `train.device = "gpu"` run trains, checkpoints, resumes and evaluates at 1024
#     agents with both engines; without a device the run is refused (tests/gpu.rs).
#
#   scripts/gpu-test.sh
#
# Fails loudly when the packages cannot be installed or no Vulkan device shows up.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 || ! ldconfig -p | grep -q libvulkan.so.1; then
    echo "== installing the Vulkan loader and lavapipe (Debian packages)"
    if [[ $(id -u) -eq 0 ]]; then sudo=""; else sudo="sudo"; fi
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi
ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null

export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/wgpu}"
echo "== cargo test --release --features wgpu (target: $CARGO_TARGET_DIR)"
cargo test --release --features wgpu -p srsv-train --lib gpu_losses_and_gradients_equal_the_cpu_engine
cargo test --release --features wgpu --test gpu
