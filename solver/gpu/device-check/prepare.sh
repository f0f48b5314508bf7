#!/usr/bin/env bash
# Builds, here, what the GPU check runs on a machine with an NVIDIA GPU but no Rust
# toolchain and no Vulkan loader: the release `cardiotwin` binary, the GPU agreement tests as
# a test executable, and Debian's libvulkan1 package, all in `.gpu-check/` at the repository
# root (git-ignored). Then carry `.gpu-check` to the machine and run
# `bash solver/gpu/device-check/run.sh` there.
set -euo pipefail
cd "$(dirname "$0")/../../.."
out=.gpu-check
mkdir -p "$out"
grep -qx '/.gpu-check/' .git/info/exclude 2>/dev/null || echo '/.gpu-check/' >>.git/info/exclude

cargo build --release --locked -p cardiotwin
test_bin=$(cargo test --release --locked -p cardiotwin-solver-gpu --test agreement --no-run \
    --message-format=json 2>/dev/null |
    python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "agreement":
        print(m["executable"])' | tail -1)
cp target/release/cardiotwin "$out/cardiotwin"
cp "$test_bin" "$out/agreement"
strip "$out/cardiotwin" "$out/agreement"

# The Vulkan loader for amd64, whatever this machine is.
lists=$(mktemp -d)
mkdir -p "$lists/partial"
o="-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=$lists"
apt-get $o update -qq
(cd "$out" && rm -f ./*.deb && apt-get $o download libvulkan1)
du -sh "$out"
