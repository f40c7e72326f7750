#!/usr/bin/env bash
# Fuzzes every reader for a time budget with libFuzzer (docs/limits.md, "Fuzzing").
# Usage: scripts/fuzz.sh [SECONDS per target, default 20] [BUILD_DIR, default build-asan]
# With DICE_FUZZ_RUNS=N the budget is N executions per target instead, from a fixed seed: the
# same inputs on every machine, so CI's verdict does not depend on luck or on machine speed.
# Builds the clang sanitizer + fuzzer configuration in BUILD_DIR when its targets are missing.
# Each target starts from a fresh copy of its seed corpus (tests/fuzz/corpus/READER); inputs it
# finds go to BUILD_DIR/fuzz/work/READER, a crash to BUILD_DIR/fuzz/findings/READER/ and the
# script fails. Keep every crash found as tests/fuzz/regressions/READER/NAME after the fix.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${1:-20}"
build="${2:-build-asan}"
readers=(scene eth_ucy safetensors trace open_trace view_state checkpoint eval_shard prediction_set)
if [ ! -x "$build/tests/fuzz/fuzz_scene" ]; then
  CC=clang-14 CXX=clang++-14 cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DDICE_SANITIZE=ON -DDICE_FUZZ=ON
  cmake --build "$build" -j "$(nproc)" --target $(printf 'fuzz_%s ' "${readers[@]}")
fi
status=0
for reader in "${readers[@]}"; do
  work="$build/fuzz/work/$reader"
  findings="$build/fuzz/findings/$reader"
  rm -rf "$work" "$findings"
  mkdir -p "$work" "$findings"
  log="$build/fuzz/$reader.log"
  # -rss_limit_mb: a reader that sizes a buffer by what the file claims shows as an OOM finding.
  # -timeout: an input that takes 10 s is a finding (a reader slower than linear); -max_len caps
  # what the fuzzer makes at 256 KB, which every reader here reads in milliseconds, so the
  # verdict does not depend on the machine. The replay CTests add 4 MB inputs for the same rule.
  budget=(-max_total_time="$seconds")
  [ -n "${DICE_FUZZ_RUNS:-}" ] && budget=(-runs="$DICE_FUZZ_RUNS" -seed=1)
  if ASAN_OPTIONS=detect_leaks=1 "$build/tests/fuzz/fuzz_$reader" "${budget[@]}" \
      -rss_limit_mb=2048 -timeout=10 -max_len=262144 -print_final_stats=1 \
      -dict=tests/fuzz/dicts/$reader.dict -artifact_prefix="$findings/" \
      "$work" "tests/fuzz/corpus/$reader" >"$log" 2>&1; then
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
    corpus=$(ls "$work" | wc -l)
    took=$(grep -o 'Done [0-9]* runs in [0-9]* second' "$log" | grep -o 'in [0-9]*' | grep -o '[0-9]*' || echo "?")
    echo "fuzz $reader: $runs executions in ${took}s, no finding (corpus grew by $corpus inputs)"
  else
    echo "fuzz $reader: FINDING (log: $log, input: $(ls "$findings" | head -1))"
    tail -40 "$log"
    status=1
  fi
done
exit $status
