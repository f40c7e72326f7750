#!/usr/bin/env bash
# Stage 2 of the bundled fold models with the residual scorer (issue 10): for each fold, a fresh
# residual scorer on the frozen stage-1 tensors of assets/models/FOLD.safetensors, trained on the
# candidates of the fold's val split (agents stage 1 never saw; every fifth block of 20 windows
# held out), then the selector, ω and r chosen on exactly those held-out windows
# (`dice eval --part held --write-selection`) and recorded in the weights file.
# usage: scripts/scorers.sh [FOLD …]   (default: all five; DATA=… overrides the data path,
#        LOSS=ce|rank (rank), EPOCHS=N (20), THREADS=2, INSTALL=0 keeps assets/models as it is;
#        for one fold: FROM=FILE takes the stage-1 tensors from FILE, RUN_DIR=DIR works there)
# Resumable: every step skips what an earlier run finished, training resumes from its checkpoint.
# Writes runs/FOLD/…; with INSTALL=1 copies the model to assets/models/FOLD.safetensors and its
# logs to assets/models/logs/FOLD.stage2.log.jsonl and FOLD.selection.json.
set -euo pipefail
# Paths given by the caller are the caller's (resolved before the cd); the defaults are the
# repository's.
[ -n "${DATA:-${DICE_DATA:-}}" ] && DATA="$(realpath -m "${DATA:-$DICE_DATA}")"
[ -n "${FROM:-}" ] && FROM="$(realpath -m "$FROM")"
[ -n "${RUN_DIR:-}" ] && RUN_DIR="$(realpath -m "$RUN_DIR")"
[ -n "${DICE:-}" ] && DICE="$(realpath -m "$DICE")"
cd "$(dirname "$0")/.."
DATA="${DATA:-$(realpath -m ../shared/data/eth_ucy)}"
THREADS="${THREADS:-2}"
LOSS="${LOSS:-rank}"
EPOCHS="${EPOCHS:-20}"
INSTALL="${INSTALL:-1}"
DICE="${DICE:-$(realpath -m build/app/dice)}"
[ -x "$DICE" ] || { echo "scorers: build first (scripts/setup.sh, then cmake --build build)"; exit 1; }
SWEEP=nms:0.3,nms:0.5,nms:0.7,nms:1,nms:1.5,nms:2,clustering:0.3,clustering:0.5,clustering:1,random
folds=("$@")
[ ${#folds[@]} -gt 0 ] || folds=(eth hotel univ zara1 zara2)
if [ ${#folds[@]} -gt 1 ] && [ -n "${FROM:-}${RUN_DIR:-}" ]; then
  echo "scorers: FROM and RUN_DIR are for one fold (the folds would share one stage-1 file)"; exit 1
fi
for F in "${folds[@]}"; do
  RUN="${RUN_DIR:-runs/$F}"
  mkdir -p "$RUN"
  STAGE1=$RUN/stage1.safetensors
  # The stage-1 tensors of the bundled model, kept apart so installing the result cannot change
  # the --init of a resumed run.
  [ -f "$STAGE1" ] || cp "${FROM:-assets/models/$F.safetensors}" "$STAGE1"
  if [ ! -f "$RUN/$F.safetensors" ]; then
    "$DICE" train --data "$DATA" --fold "$F" --stage scorer --init "$STAGE1" \
      --scorer-design residual --scorer-loss "$LOSS" --candidates val --val-limit 2000 \
      --samples 100 --steps 10 --epochs "$EPOCHS" --seed 1 --threads "$THREADS" --resume \
      --out "$RUN/$F.safetensors"
  fi
  if [ ! -f "$RUN/$F.selected.safetensors" ]; then
    "$DICE" eval --model "$RUN/$F.safetensors" --data "$DATA" --fold "$F" --split val --part held \
      --samples 100 --steps 10 --ks 20 --threads "$THREADS" --selections "$SWEEP" \
      --json "$RUN/$F.selection.json" --write-selection "$RUN/$F.selected.safetensors"
  fi
  if [ "$INSTALL" = 1 ]; then
    mkdir -p assets/models/logs
    cp "$RUN/$F.selected.safetensors" "assets/models/$F.safetensors.tmp"
    mv "assets/models/$F.safetensors.tmp" "assets/models/$F.safetensors"
    cp "$RUN/$F.safetensors.log.jsonl" "assets/models/logs/$F.stage2.log.jsonl"
    cp "$RUN/$F.selection.json" "assets/models/logs/$F.selection.json"
    echo "scorers: installed assets/models/$F.safetensors"
  fi
done
