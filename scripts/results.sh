#!/usr/bin/env bash
# The numbers of docs/results.md for one or more folds: ω and the clustering radius r chosen on
# the fold's validation split (every 10th window; by minADE20 + minFDE20), then the test split
# with the chosen ω and r and the random baseline, all on one set of samples per agent.
# usage: scripts/results.sh [FOLD …]   (default: all five; DATA=… overrides the data path,
#        TEST_STRIDE_univ=4 etc. evaluate every n-th test window of a fold, THREADS=2)
# Writes out/results/FOLD_val.json, FOLD_test.json and FOLD_choice.txt. Needs python3.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${DATA:-${DICE_DATA:-../shared/data/eth_ucy}}"
THREADS="${THREADS:-2}"
DICE="${DICE:-build/app/dice}"
OUT=out/results
mkdir -p "$OUT"
[ -x "$DICE" ] || { echo "results: build first (scripts/setup.sh, then cmake --build build)"; exit 1; }
SWEEP=nms:0.3,nms:0.5,nms:0.7,nms:1.0,nms:1.5,clustering:0.3,clustering:0.5,clustering:1.0,random
COMMON=(--data "$DATA" --samples 100 --steps 10 --threads "$THREADS")
folds=("$@")
[ ${#folds[@]} -gt 0 ] || folds=(eth hotel univ zara1 zara2)
for F in "${folds[@]}"; do
  MODEL=assets/models/$F.safetensors
  [ -f "$MODEL" ] || { echo "results: $MODEL is missing (docs/training.md trains it)"; exit 1; }
  if [ ! -f "$OUT/${F}_val.json" ]; then
    "$DICE" eval --model "$MODEL" --fold "$F" --split val --stride 10 --ks 20 "${COMMON[@]}" \
      --selections "$SWEEP" --json "$OUT/${F}_val.json.tmp"
    mv "$OUT/${F}_val.json.tmp" "$OUT/${F}_val.json"
  fi
  # The best ω and r on validation (sum of minADE20 and minFDE20).
  read -r OMEGA RADIUS < <(python3 - "$OUT/${F}_val.json" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
def best(kind, key):
    rows = [s for s in r["selections"] if s["select"] == kind]
    return min(rows, key=lambda s: s["at_k"][-1]["min_ade"] + s["at_k"][-1]["min_fde"])[key]
print(best("nms", "omega"), best("clustering", "cluster_radius"))
EOF
)
  echo "$F: chosen on val: ω = $OMEGA m, r = $RADIUS m" | tee "$OUT/${F}_choice.txt"
  stride_var="TEST_STRIDE_$F"
  STRIDE="${!stride_var:-1}"
  if [ ! -f "$OUT/${F}_test.json" ]; then
    "$DICE" eval --model "$MODEL" --fold "$F" --split test --stride "$STRIDE" "${COMMON[@]}" \
      --selections "nms:$OMEGA,clustering:$RADIUS,random" --json "$OUT/${F}_test.json.tmp"
    mv "$OUT/${F}_test.json.tmp" "$OUT/${F}_test.json"
  fi
done
