#!/usr/bin/env bash
# Stage 1 at the paper's 80 epochs for each fold (issue 10), one fold after another, resumable:
# each run checkpoints into runs/F80/stage1.safetensors.ckpt every 2 minutes and continues from
# it with --resume. A finished fold's weights and log are copied to assets/models/stage1/
# (F80.safetensors, F80.log.jsonl), where they outlive the runs/ folder of one machine; a fold
# found there is skipped. Run it again after an interruption; it picks up where it stopped. To
# carry an unfinished run to another machine, copy its checkpoint and log to
# assets/models/stage1/F80.ckpt and F80.log.jsonl and commit them: the next run resumes from it.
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
kept="$root/assets/models/stage1"
for fold in "${folds[@]}"; do
  if [ -f "$kept/${fold}80.safetensors" ]; then
    echo "stage1_80.sh: $fold done ($kept/${fold}80.safetensors)"
    continue
  fi
  dir="$root/runs/${fold}80"
  mkdir -p "$dir"
  # A run cut off before its end (the machine went away) is kept as its checkpoint and log in assets/models/stage1/
  # (F80.ckpt, F80.log.jsonl); a fresh machine resumes from there.
  if [ ! -f "$dir/stage1.safetensors.ckpt" ] && [ -f "$kept/${fold}80.ckpt" ]; then
    [ -f "$kept/${fold}80.log.jsonl" ] ||
      { echo "stage1_80.sh: $kept/${fold}80.ckpt has no ${fold}80.log.jsonl beside it" >&2; exit 1; }
    cp "$kept/${fold}80.ckpt" "$dir/stage1.safetensors.ckpt"
    cp "$kept/${fold}80.log.jsonl" "$dir/stage1.safetensors.log.jsonl"
    echo "stage1_80.sh: $fold resumes from $kept/${fold}80.ckpt"
  fi
  finished() { [ -f "$dir/stage1.safetensors" ] && grep -q '"event":"finished"' "$dir/stage1.safetensors.log.jsonl" 2>/dev/null; }
  if ! finished; then
    extra=()
    [ "$fold" = eth ] && extra=(--augment-speed 0.5:2)
    echo "stage1_80.sh: $fold -> $dir/stage1.safetensors"
    (cd "$dir" && "$dice" train --data "$data" --fold "$fold" --stage denoiser --config paper \
      --epochs 80 --seed 1 --threads "$threads" --checkpoint-every 120 --val-limit 1000 \
      "${extra[@]}" --resume --out stage1.safetensors)
    finished || { echo "stage1_80.sh: $fold stopped before its 80th epoch (run again to resume)" >&2; exit 1; }
  fi
  mkdir -p "$kept"
  cp "$dir/stage1.safetensors" "$kept/${fold}80.safetensors.tmp"
  cp "$dir/stage1.safetensors.log.jsonl" "$kept/${fold}80.log.jsonl"
  mv "$kept/${fold}80.safetensors.tmp" "$kept/${fold}80.safetensors"
  rm -f "$kept/${fold}80.ckpt"
  echo "stage1_80.sh: $fold finished, kept as $kept/${fold}80.safetensors"
done
