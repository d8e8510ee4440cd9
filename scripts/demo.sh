#!/usr/bin/env bash
# The README's first command: install, build, run the default demo scene.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
./build/dempack run scenes/demo.toml --out out/demo
echo "demo output folder: $(pwd)/out/demo (trajectory.h5, summary.json)"
