#!/usr/bin/env bash
# Installs the Debian 12 packages dice builds and tests with (xdotool and imagemagick: the
# real-input GUI test types, clicks and takes screenshots under Xvfb; python3-venv, -setuptools,
# -wheel and -pytest: the PyTorch bridge's offline install and tests, docs/pytorch.md). Safe to
# run again: apt-get skips what is there.
set -euo pipefail
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
PACKAGES=(cmake ninja-build g++ pkg-config
  libeigen3-dev nlohmann-json3-dev catch2
  libopencv-dev libimgui-dev libglfw3-dev libosmesa6-dev libstb-dev
  xvfb xauth fonts-dejavu-core xdotool imagemagick
  clang-14 libclang-rt-14-dev libomp-14-dev
  python3-torch python3-numpy python3-jsonschema
  python3-venv python3-setuptools python3-wheel python3-pytest)
missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  $SUDO apt-get update
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends "${missing[@]}"
fi
echo "setup: all ${#PACKAGES[@]} packages present"
