#!/usr/bin/env bash
# The example predictor dice did not make (python/examples/flow_mlp.py, docs/predictions.md):
# trained on the ETH fold when its bundled weights are missing (about 4 min on 2 cores,
# resumable), sampled into a prediction set of the ETH test split, and measured by
# `dice eval --predictions`; writes docs/data/flow/eth_test.json, the FLOW block of
# docs/results.md (python3 scripts/results_tables.py --write FLOW).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${DATA:-${DICE_DATA:-../shared/data/eth_ucy}}"
PY="${PYTHON:-/usr/bin/python3}"
export PYTHONPATH="$PWD/python${PYTHONPATH:+:$PYTHONPATH}"
weights=assets/models/flow_mlp_eth.safetensors
if [ ! -f "$weights" ]; then
  "$PY" python/examples/flow_mlp.py train --data "$DATA" --fold eth --epochs 40 --out "$weights" --resume
  rm -f "$weights.ckpt"
fi
mkdir -p out docs/data/flow
"$PY" python/examples/flow_mlp.py sample --data "$DATA" --fold eth --split test --weights "$weights" \
  --with-steps --out out/flow_eth_test.safetensors
build/app/dice eval --predictions out/flow_eth_test.safetensors \
  --selections first,clustering:0.3,kmedoids,random --json docs/data/flow/eth_test.json
