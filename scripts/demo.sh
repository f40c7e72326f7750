#!/usr/bin/env bash
# Sets up, builds and runs the main job on the bundled default: one prediction with the bundled
# model on the bundled demo scene, its trace written to out/trace.json.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release
cmake --build build -j "$(nproc)" --target dice
mkdir -p out
build/app/dice predict --model assets/models/tiny.safetensors \
  --scene assets/scenes/pedestrians.json --index 0 \
  --samples 100 --steps 10 --k 20 --select nms --omega 1.0 --seed 0 \
  --json out/trace.json
