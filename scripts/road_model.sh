#!/usr/bin/env bash
# The bundled map model (issue 10, the map branch): the tiny config with "use_map": true trained
# on a set of synthetic road scenes, its residual scorer on the set's val split, the selection
# chosen on the held-out val windows, then the test split with the lanes, with the lanes removed
# (--no-lanes, the same windows) and, as a control, a model of the same config without the map
# branch trained the same way. Every step skips what an earlier run finished; training resumes.
# usage: scripts/road_model.sh   (THREADS=1; INSTALL=1 copies the model and logs to assets/models)
# Writes runs/roads (the scene set), runs/road and runs/road-nomap; with INSTALL=1 also
# assets/models/tiny-road.safetensors, its logs and docs/data/road/*.json.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
DICE="$(realpath -m "${DICE:-$root/build/app/dice}")"
THREADS="${THREADS:-1}"
INSTALL="${INSTALL:-1}"
[ -x "$DICE" ] || { echo "road_model: build first (scripts/setup.sh, then cmake --build build)"; exit 1; }
# Vehicles move about 12× as far per step as pedestrians (data_scale 2.47 m against 0.21 m), so
# the sweep covers wider ω and r than the pedestrian folds' 0.3–2 m.
SWEEP=nms:1,nms:2,nms:3,nms:4,nms:6,nms:8,nms:12,clustering:0.5,clustering:1,clustering:2,clustering:4,random
[ -d runs/roads ] || "$DICE" synth --kind road --count 40 --seed 1 --out-dir runs/roads
mkdir -p runs/road runs/road-nomap
# Relative to runs/road and runs/road-nomap: the checkpoints record the path as given.
S=../roads
done_training() { [ -f "$1" ] && grep -q '"event":"finished"' "$1.log.jsonl" 2>/dev/null; }
cd runs/road
# The tiny config as `dice model info` prints it, with the map branch on.
if [ ! -f map_tiny.json ]; then
  "$DICE" model init --config tiny --seed 1 --out tiny-init.safetensors >/dev/null
  "$DICE" model info --model tiny-init.safetensors | sed -n '2,$p' |
    sed 's/"use_map": false/"use_map": true/' > map_tiny.json.tmp
  mv map_tiny.json.tmp map_tiny.json
fi
done_training stage1.safetensors ||
  "$DICE" train --scenes "$S" --stage denoiser --config map_tiny.json --epochs 40 --seed 1 \
    --threads "$THREADS" --checkpoint-every 120 --resume --out stage1.safetensors
done_training road.safetensors || "$DICE" train --scenes "$S" --stage scorer --init stage1.safetensors \
  --scorer-design residual --scorer-loss rank --candidates val --val-limit 2000 --samples 100 \
  --steps 10 --epochs 20 --seed 1 --threads "$THREADS" --resume --out road.safetensors
[ -f road.selected.safetensors ] || "$DICE" eval --model road.safetensors --scenes "$S" --split val \
  --part held --samples 100 --steps 10 --ks 20 --threads "$THREADS" --selections "$SWEEP" \
  --json road.selection.json --write-selection road.selected.safetensors
# Results are written here and copied to docs/data/road on install, so a fresh clone (which has
# the committed docs/data but no runs/) measures its own model instead of keeping old numbers.
out=$root/runs/road
for lanes in lanes no_lanes; do
  flag=()
  [ "$lanes" = no_lanes ] && flag=(--no-lanes)
  [ -f "$out/test_$lanes.json" ] || "$DICE" eval --model road.selected.safetensors --scenes "$S" \
    --split test "${flag[@]}" --samples 100 --steps 10 --threads "$THREADS" \
    --selections nms,clustering,random --json "$out/test_$lanes.json"
done
cd ../road-nomap
sed 's/"use_map": true/"use_map": false/' ../road/map_tiny.json > nomap_tiny.json
done_training stage1.safetensors ||
  "$DICE" train --scenes "$S" --stage denoiser --config nomap_tiny.json --epochs 40 --seed 1 \
    --threads "$THREADS" --checkpoint-every 120 --resume --out stage1.safetensors
# Scorer-free selections only (this model has no trained scorer): clustering at the map model's r.
[ -f "$out/test_nomap_model.json" ] || "$DICE" eval --model stage1.safetensors --scenes "$S" \
  --split test --samples 100 --steps 10 --threads "$THREADS" --selections clustering:2,random \
  --json "$out/test_nomap_model.json"
cd "$root"
if [ "$INSTALL" = 1 ]; then
  cp runs/road/road.selected.safetensors assets/models/tiny-road.safetensors.tmp
  mv assets/models/tiny-road.safetensors.tmp assets/models/tiny-road.safetensors
  cp runs/road/map_tiny.json assets/models/logs/tiny-road.config.json
  cp runs/road/stage1.safetensors.log.jsonl assets/models/logs/tiny-road.stage1.log.jsonl
  cp runs/road/road.safetensors.log.jsonl assets/models/logs/tiny-road.stage2.log.jsonl
  cp runs/road/road.selection.json assets/models/logs/tiny-road.selection.json
  cp runs/road-nomap/stage1.safetensors.log.jsonl assets/models/logs/tiny-road-nomap.stage1.log.jsonl
  mkdir -p docs/data/road
  for f in test_lanes test_no_lanes test_nomap_model; do cp "runs/road/$f.json" "docs/data/road/$f.json"; done
  echo "road_model: installed assets/models/tiny-road.safetensors"
fi
