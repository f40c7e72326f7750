#!/usr/bin/env bash
# Sets up, builds and runs the whole test suite: the GCC Release build, then the same suite
# built by clang under AddressSanitizer + UBSan (clang's UBSan sees more than GCC's) with the
# libFuzzer targets, which then fuzz every reader for a short budget (docs/limits.md).
# Usage: scripts/test.sh [--no-sanitize]   (DICE_FUZZ_RUNS executions per reader, default 20000)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
jobs=$(nproc)
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release
cmake --build build -j "$jobs"
(cd build && ctest --output-on-failure -j "$jobs")
if [ "${1:-}" != "--no-sanitize" ]; then
  CC=clang-14 CXX=clang++-14 cmake -S . -B build-asan -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DDICE_SANITIZE=ON -DDICE_FUZZ=ON
  cmake --build build-asan -j "$jobs"
  # Mesa keeps some allocations until exit; tests/lsan.supp names only those libraries.
  (cd build-asan && ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1 \
    LSAN_OPTIONS="suppressions=$PWD/../tests/lsan.supp:print_suppressions=0" ctest --output-on-failure -j "$jobs")
  # A fixed number of executions from a fixed seed: the verdict is the same on every machine.
  DICE_FUZZ_RUNS="${DICE_FUZZ_RUNS:-20000}" bash scripts/fuzz.sh 0 build-asan
fi
