#!/usr/bin/env bash
# Installs what dempack needs to build, test and plot on Debian 12, non-interactively.
# Idempotent: packages already present are left alone and apt is only called when
# something is missing. Run as root (or with sudo available).
set -euo pipefail

packages=(
  build-essential cmake pkg-config
  libeigen3-dev libxsimd-dev libtbb-dev libhdf5-dev hdf5-tools
  libbenchmark-dev libgtest-dev libgmock-dev
  libcli11-dev libtoml11-dev nlohmann-json3-dev
  clang libclang-rt-dev   # libFuzzer and the sanitizer runtimes (scripts/fuzz.sh; only recommended by clang)
  python3 python3-numpy python3-matplotlib python3-h5py
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "setup: installing ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -q
  $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
else
  echo "setup: all packages present"
fi
