#!/usr/bin/env bash
# The scorer ablation of docs/results.md (issue 10): on the bundled zara1 stage 1 (frozen), fresh
# scorers that differ in one thing at a time — design (the paper's eq. 9 against the residual
# one), target (CE against rank) and training source (candidates of the training split against
# candidates of the val split, the same number of agents) — each evaluated on the same samples
# of every 4th zara1 test window with fixed selection values (nothing is chosen on test).
# usage: scripts/ablation.sh   (DATA=… overrides the data path, THREADS=2, EPOCHS=20)
# Resumable: a scorer that finished is kept in runs/ablation/NAME/, a result JSON in
# docs/data/ablation/zara1_NAME.json is kept (delete it to re-run); candidate caches are drawn
# once per source and copied to the other runs of that source.
set -euo pipefail
[ -n "${DATA:-${DICE_DATA:-}}" ] && DATA="$(realpath -m "${DATA:-$DICE_DATA}")"
cd "$(dirname "$0")/.."
DATA="${DATA:-$(realpath -m ../shared/data/eth_ucy)}"
THREADS="${THREADS:-2}"
EPOCHS="${EPOCHS:-20}"
DICE="$(realpath -m build/app/dice)"
[ -x "$DICE" ] || { echo "ablation: build first (scripts/setup.sh, then cmake --build build)"; exit 1; }
STAGE1=assets/models/stage1/zara180.safetensors
[ -f "$STAGE1" ] || { echo "ablation: $STAGE1 is missing (scripts/stage1_80.sh zara1 trains it)"; exit 1; }
# As many training-split agents as the bundled scorer's val-split fitted part had.
LIMIT=$(grep -o '"train_agents":[0-9]*' assets/models/logs/zara1.stage2.log.jsonl | head -n 1 | cut -d: -f2)
[ -n "$LIMIT" ] || { echo "ablation: assets/models/logs/zara1.stage2.log.jsonl names no train_agents"; exit 1; }
OUT=docs/data/ablation
mkdir -p "$OUT" runs/ablation
# name design loss source
runs=("paper paper ce train" "paper-val paper ce val" "ce residual ce val" "rank residual rank val"
      "train residual rank train")
for spec in "${runs[@]}"; do
  read -r name design loss source <<<"$spec"
  dir=runs/ablation/$name
  mkdir -p "$dir"
  model=$dir/zara1.safetensors
  if [ ! -f "$model" ]; then
    # An earlier run of the same source lends its candidates (same stage 1, agents, M, S and
    # seed, so the cache keys match and the draw is skipped).
    for earlier in "${runs[@]}"; do
      read -r other _ _ other_source <<<"$earlier"
      [ "$other" = "$name" ] && break
      if [ "$other_source" = "$source" ] && [ -d "runs/ablation/$other/zara1.safetensors.samples" ]; then
        [ -d "$model.samples" ] || cp -r "runs/ablation/$other/zara1.safetensors.samples" "$model.samples"
        break
      fi
    done
    extra=(--val-limit 2000)
    [ "$source" = train ] && extra=(--limit "$LIMIT" --val-limit 1000)
    "$DICE" train --data "$DATA" --fold zara1 --stage scorer --init "$STAGE1" \
      --scorer-design "$design" --scorer-loss "$loss" --candidates "$source" "${extra[@]}" \
      --samples 100 --steps 10 --epochs "$EPOCHS" --seed 1 --threads "$THREADS" --resume \
      --out "$model"
  fi
  if [ ! -f "$OUT/zara1_$name.json" ]; then
    "$DICE" eval --model "$model" --data "$DATA" --fold zara1 --stride 4 --samples 100 --steps 10 \
      --ks 1,20 --threads "$THREADS" --selections nms:0.5,nms:1,clustering:0.3,random \
      --json "$OUT/zara1_$name.json.tmp"
    mv "$OUT/zara1_$name.json.tmp" "$OUT/zara1_$name.json"
  fi
done
python3 scripts/results_tables.py --ablation
