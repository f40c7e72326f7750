#!/usr/bin/env bash
# The paper's Fig. 3 on one fold: minADE20/minFDE20 (scoring + NMS with the ω recorded in the
# weights, chosen on the fold's validation split, and random selection) against the DDIM step count S at M = 100 and
# against the sample count M at S = 10, plus the latency of each setting from `dice bench` with
# the same model (run it on a quiet machine: the bench measures, the evaluation does not).
# usage: scripts/fig3.sh [FOLD] [OMEGA]   (default eth and the ω the model records)
#        STRIDE=2 evaluates every 2nd test window; THREADS=2; DATA=… the data path;
#        SKIP_BENCH=1 leaves the latency bench for later (it needs a quiet machine).
# Writes docs/data/fig3/FOLD_steps_S.json, FOLD_samples_M.json and FOLD_bench_{steps,samples}.json.
set -euo pipefail
cd "$(dirname "$0")/.."
F="${1:-eth}"
DATA="${DATA:-${DICE_DATA:-../shared/data/eth_ucy}}"
THREADS="${THREADS:-2}"
STRIDE="${STRIDE:-1}"
DICE="${DICE:-build/app/dice}"
MODEL=assets/models/$F.safetensors
OUT=docs/data/fig3
mkdir -p "$OUT"
# Without OMEGA: the ω the weights file records (chosen on val by scripts/scorers.sh).
OMEGA="${2:-}"
NMS=nms${OMEGA:+:$OMEGA}
echo "fig3: fold $F, $NMS (no value: the model's recorded ω), every ${STRIDE}th test window"
run() {  # name, extra flags…
  local name=$1
  shift
  [ -f "$OUT/${F}_$name.json" ] && return
  "$DICE" eval --model "$MODEL" --data "$DATA" --fold "$F" --split test --stride "$STRIDE" \
    --ks 20 --threads "$THREADS" --selections "$NMS,random" "$@" --json "$OUT/${F}_$name.json.tmp"
  mv "$OUT/${F}_$name.json.tmp" "$OUT/${F}_$name.json"
}
for S in 2 5 10 20 50 100 200; do run "steps_$S" --samples 100 --steps "$S"; done
for M in 20 50 200 500; do run "samples_$M" --samples "$M" --steps 10; done
[ -n "${SKIP_BENCH:-}" ] && exit 0  # e.g. while training shares the machine; run the bench later
[ -f "$OUT/${F}_bench_steps.json" ] ||
  "$DICE" bench --model "$MODEL" --threads "$THREADS" --steps 2,5,10,20,50,100,200 --samples 100 \
    --ddpm-samples 0 --json "$OUT/${F}_bench_steps.json"
[ -f "$OUT/${F}_bench_samples.json" ] ||
  "$DICE" bench --model "$MODEL" --threads "$THREADS" --samples 20,50,100,200,500 --ddpm-samples 0 \
    --json "$OUT/${F}_bench_samples.json"
