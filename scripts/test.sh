#!/usr/bin/env bash
# The README's second command: install, build, run the whole test suite, then the
# fuzzers (scripts/fuzz.sh: about 20 s per target, DEMPACK_FUZZ_SECONDS changes it).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
ctest --test-dir build --output-on-failure -j "$(nproc)"
bash scripts/fuzz.sh
