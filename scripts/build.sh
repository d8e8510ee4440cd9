#!/usr/bin/env bash
# Configures and builds dempack (Release, host vector instructions) into ./build.
# Extra arguments go to cmake, e.g. scripts/build.sh -DDEMPACK_NATIVE=OFF for a portable binary.
set -euo pipefail
cd "$(dirname "$0")/.."
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release "$@" >/dev/null
cmake --build build -j "$(nproc)"
