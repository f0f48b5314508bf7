#!/usr/bin/env bash
# The GPU check on a real device, from what prepare.sh left in `.gpu-check/`: the agreement
# tests (GPU against the CPU reference), then the benchmarks the GPU issue asks for. Prints
# every figure and writes them as JSON to $OUT (or ./gpu-check-out). Sizes can be lowered
# for a quick run on a software driver: NIEDERER_DX, NIEDERER_DT, VENTRICLE_DX, VENTRICLE_MS.
set -uo pipefail
cd "$(dirname "$0")/../../.."
bin=.gpu-check
out=${OUT:-gpu-check-out}
mkdir -p "$out"
if ! ldconfig -p | grep -q 'libvulkan\.so\.1'; then
    for f in "$bin"/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
    export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
fi
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
export CARDIOTWIN_REQUIRE_GPU=1 RUST_LOG=${RUST_LOG:-info}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>&1 | tee "$out/gpu.txt"
rc=0
echo "== agreement tests"
"$bin/agreement" --nocapture --test-threads 1 2>&1 | tee "$out/agreement.txt" || rc=1
echo "== Niederer"
"$bin/cardiotwin" bench niederer --backend gpu --dx "${NIEDERER_DX:-0.1}" \
    --dt "${NIEDERER_DT:-0.005}" --json | tee "$out/niederer.json" || rc=1
echo "== ToR-ORd ventricle"
"$bin/cardiotwin" bench ventricle --backend gpu --dx "${VENTRICLE_DX:-0.5}" --dt 0.01 \
    --ms "${VENTRICLE_MS:-1000}" --beats 3 --json | tee "$out/ventricle.json" || rc=1
exit $rc
