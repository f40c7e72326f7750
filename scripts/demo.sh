#!/usr/bin/env bash
# Sets up, builds and runs the main job on the bundled default: one prediction with the bundled
# paper-size model trained on the ETH fold (assets/models/eth.safetensors) on the bundled demo
# scene, its trace
# written to out/trace.json, then the figures of that trace rendered headlessly from it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release
cmake --build build -j "$(nproc)" --target dice
mkdir -p out
build/app/dice predict --model assets/models/eth.safetensors \
  --scene assets/scenes/pedestrians.json --index 0 \
  --samples 100 --steps 10 --k 20 --select nms --omega 0.5 --seed 0 \
  --json out/trace.json
build/app/dice render --trace out/trace.json --layout steps --out out/figure.png
build/app/dice render --trace out/trace.json --layout panel --out out/panel.png
echo "demo: trace out/trace.json, figures out/figure.png (steps, the paper's Fig. 2) and" \
  "out/panel.png (final selection with NMS drawn)"
