#!/usr/bin/env bash
# Issue 28's protocol for the bundled fold models: the selection of each (selector and its
# parameter among NMS ω, clustering r, k-medoids uniform and weighted) chosen on the held-out val
# windows the scorer never trained on (`dice eval --part held --write-selection`), recorded in
# assets/models/FOLD.safetensors, then every test window evaluated once with the recorded
# selection beside NMS (the paper's scoring + NMS, the reproduction's reference), clustering,
# uniform and weighted k-medoids and random-K, all on the same samples; and eth and hotel again
# with noise seeds 1 and 2.
# usage: scripts/selection.sh [FOLD …]   (default: all five; DATA=… overrides the data path,
#        THREADS=2; PRECISION_univ=bf16 as the results page's univ row)
# Resumable: a finished file is kept (delete it to re-run). Per-window JSON goes to
# runs/selection/, the summaries with paired intervals and the val sweep to docs/data/selection/
# (scripts/selection_summary.py); assets/models/logs/FOLD.selection.json stays the earlier
# NMS-and-clustering sweep the results page's other tables were chosen by.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${DATA:-${DICE_DATA:-../shared/data/eth_ucy}}"
THREADS="${THREADS:-2}"
DICE="${DICE:-build/app/dice}"
RUNS=runs/selection
OUT=docs/data/selection
mkdir -p "$RUNS" "$OUT"
[ -x "$DICE" ] || { echo "selection: build first (scripts/setup.sh, then cmake --build build)"; exit 1; }
SWEEP=nms:0.3,nms:0.5,nms:0.7,nms:1,nms:1.5,nms:2,clustering:0.3,clustering:0.5,clustering:1
SWEEP=$SWEEP,kmedoids,kmedoids:0.5,kmedoids:1,kmedoids:2,kmedoids:4,kmedoids:8,kmedoids:16,random
folds=("$@")
[ ${#folds[@]} -gt 0 ] || folds=(eth hotel univ zara1 zara2)

precision_of() { local v="PRECISION_$1"; echo "${!v:-$([ "$1" = univ ] && echo bf16 || echo fp32)}"; }

# 1. Choose on val (held part) and record it.
for F in "${folds[@]}"; do
  MODEL=assets/models/$F.safetensors
  if [ ! -f "$RUNS/${F}_val.json" ]; then
    "$DICE" eval --model "$MODEL" --data "$DATA" --fold "$F" --split val --part held \
      --samples 100 --steps 10 --ks 20 --threads "$THREADS" --selections "$SWEEP" \
      --json "$RUNS/${F}_val.json.tmp" --write-selection "$RUNS/$F.selected.safetensors"
    cp "$RUNS/$F.selected.safetensors" "$MODEL.tmp" && mv "$MODEL.tmp" "$MODEL"
    mv "$RUNS/${F}_val.json.tmp" "$RUNS/${F}_val.json"
  fi
done

# 2. Every test window once; eth and hotel also with noise seeds 1 and 2.
for F in "${folds[@]}"; do
  MODEL=assets/models/$F.safetensors
  # The weighted entry: the best k-medoids temperature on val (the recorded one may be uniform).
  T=$(/usr/bin/python3 -c "
import json, sys
j = json.load(open('$RUNS/${F}_val.json'))
w = [s for s in j['selections'] if s['select'] == 'kmedoids' and s['medoid_temperature'] is not None]
print('%g' % min(w, key=lambda s: s['at_k'][-1]['min_fde'])['medoid_temperature'])")
  seeds=(0)
  if [ "$F" = eth ] || [ "$F" = hotel ]; then seeds=(0 1 2); fi
  for S in "${seeds[@]}"; do
    name="${F}_test"
    [ "$S" = 0 ] || name="${F}_test_seed$S"
    [ -f "$RUNS/$name.json" ] && continue
    "$DICE" eval --model "$MODEL" --data "$DATA" --fold "$F" --split test --samples 100 \
      --steps 10 --ks 1,5,10,20 --threads "$THREADS" --precision "$(precision_of "$F")" \
      --seed "$S" --per-agent --selections "$(/usr/bin/python3 -c "
import json, subprocess
info = subprocess.run(['$DICE', 'model', 'info', '--model', '$MODEL'], capture_output=True,
                      text=True, check=True).stdout.splitlines()[0]
sel = json.loads(info[info.index('{'):info.rindex('}') + 1])
rec = sel['selector'] if sel['selector'] != 'kmedoids' or sel['medoid_temperature'] is None \
    else 'kmedoids:%g' % sel['medoid_temperature']
order = [rec] + [s for s in ['nms', 'clustering', 'kmedoids', 'kmedoids:$T', 'random'] if s != rec]
print(','.join(order))")" --json "$RUNS/$name.json.tmp"
    mv "$RUNS/$name.json.tmp" "$RUNS/$name.json"
  done
done
/usr/bin/python3 scripts/selection_summary.py "$RUNS" "$OUT"
