#!/usr/bin/env bash
# Stage 1 at the paper's 80 epochs for each fold (issue 10), one fold after another, resumable:
# each run checkpoints into runs/F80/stage1.safetensors.ckpt every 2 minutes and continues from
# it with --resume, and a fold whose log says "finished" is skipped. Run it again after an
# interruption (or a session's end); it picks up where it stopped.
#
# The ETH fold trains with speed augmentation from the first step (--augment-speed 0.5:2, not
# in the paper): the ETH test recording is faster than the four it trains on (docs/results.md).
# The other folds train as the paper does.
#
# Usage: scripts/stage1_80.sh [FOLD ...]   (default: eth univ zara2 zara1 hotel)
#        DATA=DIR (default $DICE_DATA, else ../shared/data/eth_ucy), THREADS (default 2)
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
dice="$root/build/app/dice"
data="${DATA:-${DICE_DATA:-$root/../shared/data/eth_ucy}}"
threads="${THREADS:-2}"
[ -x "$dice" ] || { echo "stage1_80.sh: $dice not built (cmake --build build)" >&2; exit 1; }
[ -d "$data" ] || { echo "stage1_80.sh: no ETH/UCY data at $data (set DATA)" >&2; exit 1; }
folds=("$@")
[ ${#folds[@]} -gt 0 ] || folds=(eth univ zara2 zara1 hotel)
for fold in "${folds[@]}"; do
  dir="$root/runs/${fold}80"
  mkdir -p "$dir"
  if [ -f "$dir/stage1.safetensors" ] && grep -q '"event":"finished"' "$dir/stage1.safetensors.log.jsonl" 2>/dev/null; then
    echo "stage1_80.sh: $fold done ($dir/stage1.safetensors)"
    continue
  fi
  extra=()
  [ "$fold" = eth ] && extra=(--augment-speed 0.5:2)
  echo "stage1_80.sh: $fold -> $dir/stage1.safetensors"
  (cd "$dir" && "$dice" train --data "$data" --fold "$fold" --stage denoiser --config paper \
    --epochs 80 --seed 1 --threads "$threads" --checkpoint-every 120 --val-limit 1000 \
    "${extra[@]}" --resume --out stage1.safetensors)
done
