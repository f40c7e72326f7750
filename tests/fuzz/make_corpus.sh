#!/usr/bin/env bash
# Regenerates the seed corpus of every fuzz target from the dice binary, so the seeds are
# files dice itself writes (small ones: a fuzzer mutates short inputs faster).
# Usage: tests/fuzz/make_corpus.sh [BUILD_DIR]   (default build)
set -euo pipefail
cd "$(dirname "$0")/../.."
dice="${1:-build}/app/dice"
corpus=tests/fuzz/corpus
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# Scenes: a short synthetic pedestrian scene and a short road scene with lanes.
"$dice" synth --kind pedestrians --seed 3 --steps 24 --groups 2 --out "$corpus/scene/pedestrians.json" >/dev/null
"$dice" synth --kind road --seed 4 --steps 24 --vehicles 3 --out "$corpus/scene/road.json" >/dev/null

# ETH/UCY text in the files' own layout (tab separated, ids written as 1.0).
printf '0.0\t1.0\t1.25\t3.5\n10.0\t1.0\t1.5\t3.25\n10.0\t2.0\t-0.5\t2.0\n20.0\t1.0\t1.75\t3.0\n20.0\t2.0\t-0.25\t2.25\n' \
  > "$corpus/eth_ucy/two_agents.txt"
printf '780 1 8.46 3.59\n790 1 9.57 3.79\n800 1 10.67 3.99\n800 2 3.0 4.0\n810 2 3.5 4.2\n' \
  > "$corpus/eth_ucy/spaces.txt"

# A micro model (every width at its smallest that divides), its trace and a checkpoint.
cat > "$tmp/micro.json" <<'JSON'
{"name": "dice-micro", "T_p": 3, "T_f": 2, "dt": 0.4, "data_scale": 1.0, "neighbour_radius": 10.0,
 "d_context": 4, "enc_heads": 1, "enc_ffn": 4, "enc_temporal_layers": 1, "use_map": true,
 "d_model": 4, "heads": 1, "ffn": 4, "layers": 1, "head_widths": [4, 2],
 "scorer_d": 4, "scorer_heads": 1, "scorer_ffn": 4, "scorer_scale": 1.0,
 "H": 4, "beta_1": 0.0001, "beta_H": 0.05, "dropout": 0.1, "lambda": 1.5, "tau": 1.0}
JSON
"$dice" model init --config "$tmp/micro.json" --seed 1 --out "$corpus/safetensors/micro.safetensors" >/dev/null
"$dice" predict --model "$corpus/safetensors/micro.safetensors" --scene "$corpus/scene/road.json" \
  --samples 3 --k 2 --steps 2 --json "$corpus/trace/ddim.json" >/dev/null
"$dice" predict --model "$corpus/safetensors/micro.safetensors" --scene "$corpus/scene/road.json" \
  --samples 2 --k 1 --sampler ddpm --steps 4 --select clustering --radius 0.5 \
  --json "$corpus/trace/ddpm.json" >/dev/null
"$dice" train --scene "$corpus/scene/pedestrians.json" --stage denoiser --config "$tmp/micro.json" \
  --epochs 1 --stop-after-steps 1 --out "$tmp/m.safetensors" >/dev/null
cp "$tmp/m.safetensors.ckpt" "$corpus/checkpoint/micro.ckpt"
printf '{"epoch":0,"step_in_epoch":3,"global_step":3,"data_rng":"123","dropout_rng":"456","elapsed":1.5,"last_val":0.25}' \
  > "$corpus/checkpoint/train_state.json"

# A whole view state, and a partial one (the reader fills in defaults).
cat > "$corpus/view_state/full.json" <<'JSON'
{"version": 1, "camera": {"frame": "world", "fit": false, "centre_x": 3.5, "centre_y": -1.0,
 "pixels_per_metre": 40.0}, "timeline": {"position": 4, "x0": false, "ghost": true, "follow": 7,
 "playing": false, "loop": true, "speed": 1.0}, "highlight": 3, "edit_mode": false,
 "colour_by_score": true, "layers": {"lanes": true, "neighbours": true, "history": true,
 "truth": true, "samples": true, "kept": true, "suppressed": false, "omega": true,
 "colour_bar": true}, "knobs": {"M": 100, "steps": 10, "sampler": "ddim", "seed": 0, "K": 20,
 "selector": "nms", "omega": 0.5}, "compare": {"on": false, "model": "",
 "knobs": {"M": 50, "steps": 5, "sampler": "ddim", "seed": 1, "K": 10, "selector": "random",
 "omega": 1.0}}, "panels": {"open": true, "timeline": true, "scorer": false, "failures": false,
 "export": false}}
JSON
printf '{"version": 1, "camera": {"frame": "agent"}}' > "$corpus/view_state/partial.json"
echo "corpus written under $corpus"
