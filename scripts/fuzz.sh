#!/usr/bin/env bash
# Builds the libFuzzer targets of tests/fuzz/ (clang, -fsanitize=fuzzer,address,undefined)
# and runs each for a bounded time on its committed seed corpus (tests/fuzz/corpus/<target>).
# Fails (non-zero) when a target crashes, hangs, leaks or trips a sanitizer; the input that
# did it is left in BUILD/artifacts/<target>/ and printed.
#
# Environment:
#   DEMPACK_FUZZ_SECONDS   seconds per target (default 20)
#   DEMPACK_FUZZ_BUILD     build folder (default build-fuzz in the repository root)
#   DEMPACK_FUZZ_TARGETS   targets to run (default "scene csv checkpoint")
# Extra arguments are passed to every fuzzer (e.g. -jobs=2, -seed=1).
# New inputs the fuzzers find go to BUILD/corpus/<target>; the committed corpus is only read.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
seconds=${DEMPACK_FUZZ_SECONDS:-20}
build=${DEMPACK_FUZZ_BUILD:-$root/build-fuzz}
targets=${DEMPACK_FUZZ_TARGETS:-scene csv checkpoint}
mkdir -p "$build/generated"
build=$(cd "$build" && pwd)

command -v clang++ >/dev/null || { echo "fuzz: clang++ not found (bash scripts/setup.sh installs it)" >&2; exit 1; }

# The build-info header that CMake generates for the main build (checkpoints record it).
version=$(sed -n 's/^project(dempack VERSION \([0-9.]*\).*/\1/p' CMakeLists.txt)
info=$(printf '#pragma once\n#define DEMPACK_VERSION "%s"\n#define DEMPACK_BUILD_FLAGS "clang fuzz -O1 sanitizers"\n' "$version")
header="$build/generated/dempack_build_info.hpp"
[ -f "$header" ] && [ "$(cat "$header")" = "$info" ] || printf '%s\n' "$info" >"$header"

start=$(date +%s)
make -s -f tests/fuzz/Makefile ROOT="$root" BUILD="$build" -j "$(nproc)"
echo "fuzz: built in $(( $(date +%s) - start )) s"

failed=()
for t in $targets; do
  bin="$build/fuzz_$t"
  seeds="$root/tests/fuzz/corpus/$t"
  work="$build/corpus/$t"
  artifacts="$build/artifacts/$t"
  rm -rf "$artifacts"  # only this run's findings are listed
  mkdir -p "$work" "$artifacts"
  dict=()
  [ -f "$root/tests/fuzz/$t.dict" ] && dict=(-dict="$root/tests/fuzz/$t.dict")
  log="$build/fuzz_$t.log"
  echo "fuzz: $t for ${seconds} s"
  if "$bin" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -max_len=8192 \
       -print_final_stats=1 -artifact_prefix="$artifacts/" "${dict[@]}" "$@" "$work" "$seeds" >"$log" 2>&1; then
    grep -E '^stat::number_of_executed_units|^#[0-9]+.*DONE' "$log" | tail -n 2 | sed 's/^/  /' || true
  else
    echo "fuzz: $t FAILED; last lines of $log:" >&2
    tail -n 40 "$log" >&2
    ls -1 "$artifacts" | sed "s|^|  artifact: $artifacts/|" >&2
    failed+=("$t")
  fi
done
echo "fuzz: done in $(( $(date +%s) - start )) s"
if ((${#failed[@]})); then
  echo "fuzz: failing targets: ${failed[*]}" >&2
  exit 1
fi
