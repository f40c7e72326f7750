#!/usr/bin/env bash
# The numbers of docs/results.md for one or more folds: the test split of each bundled fold
# model with the selection settings its weights file records (chosen on the fold's val split by
# scripts/scorers.sh, never on test), clustering at the recorded r and random-K, all on one set
# of samples per agent.
# usage: scripts/results.sh [FOLD …]   (default: all five; DATA=… overrides the data path,
#        TEST_STRIDE_univ=4 etc. evaluate every n-th test window of a fold, THREADS=2,
#        PRECISION=bf16 the denoiser's GEMMs in BF16)
# Writes docs/data/results/FOLD_test.json (and eth_test_x0.6.json); an existing file is kept (delete it to re-run).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${DATA:-${DICE_DATA:-../shared/data/eth_ucy}}"
THREADS="${THREADS:-2}"
PRECISION="${PRECISION:-fp32}"
DICE="${DICE:-build/app/dice}"
OUT=docs/data/results
mkdir -p "$OUT"
[ -x "$DICE" ] || { echo "results: build first (scripts/setup.sh, then cmake --build build)"; exit 1; }
folds=("$@")
[ ${#folds[@]} -gt 0 ] || folds=(eth hotel univ zara1 zara2)
for F in "${folds[@]}"; do
  MODEL=assets/models/$F.safetensors
  [ -f "$MODEL" ] || { echo "results: $MODEL is missing (docs/training.md trains it)"; exit 1; }
  # The tables call ω and r "chosen on val": a model without recorded settings has none.
  "$DICE" model info --model "$MODEL" | head -1 | grep -q '"selector"' ||
    { echo "results: $MODEL records no selection settings (scripts/scorers.sh $F chooses them on val)"; exit 1; }
  stride_var="TEST_STRIDE_$F"
  STRIDE="${!stride_var:-1}"
  if [ ! -f "$OUT/${F}_test.json" ]; then
    "$DICE" eval --model "$MODEL" --data "$DATA" --fold "$F" --split test --stride "$STRIDE" \
      --samples 100 --steps 10 --threads "$THREADS" --precision "$PRECISION" \
      --selections nms,clustering,random --json "$OUT/${F}_test.json.tmp"
    mv "$OUT/${F}_test.json.tmp" "$OUT/${F}_test.json"
  fi
  # ETH also in MID's convention: test coordinates × 0.6 before the model (research/peers.md
  # §1.8); the tables show the errors both back in the recording's metres and left scaled.
  if [ "$F" = eth ] && [ ! -f "$OUT/eth_test_x0.6.json" ]; then
    "$DICE" eval --model "$MODEL" --data "$DATA" --fold eth --split test --input-scale 0.6 \
      --samples 100 --steps 10 --threads "$THREADS" --precision "$PRECISION" \
      --selections nms,clustering,random --json "$OUT/eth_test_x0.6.json.tmp"
    mv "$OUT/eth_test_x0.6.json.tmp" "$OUT/eth_test_x0.6.json"
  fi
done
