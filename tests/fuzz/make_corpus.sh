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
# A shard of an evaluation: two windows of the road scene, two selections, two values of K.
"$dice" eval --model "$corpus/safetensors/micro.safetensors" --scene "$corpus/scene/road.json" \
  --samples 3 --steps 2 --ks 1,2 --selections nms:0.5,random --limit 4 --threads 1 --shard 1/2 \
  --json "$corpus/eval_shard/shard.json" >/dev/null
# A prediction set: the same windows' samples, scores, history, truth and neighbours.
"$dice" eval --model "$corpus/safetensors/micro.safetensors" --scene "$corpus/scene/road.json" \
  --samples 3 --steps 2 --ks 1,2 --selections first,random --limit 3 --threads 1 \
  --write-predictions "$corpus/prediction_set/road.safetensors" >/dev/null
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
# A state that records what is open: source paths, the window and an edited scene.
cat > "$corpus/view_state/with_source.json" <<'JSON'
{
 "attention_head": -1,
 "camera": {
  "centre_x": 0.0,
  "centre_y": 0.0,
  "fit": true,
  "frame": "world",
  "pixels_per_metre": 40.0
 },
 "colour_by_score": true,
 "colour_scale": "rank",
 "compare": {
  "knobs": {
   "K": 20,
   "M": 100,
   "omega": 2.0,
   "sampler": "ddim",
   "seed": 0,
   "selector": "nms",
   "steps": 5
  },
  "model": "",
  "on": false
 },
 "density_of": "endpoints",
 "edit_mode": false,
 "highlight": -1,
 "knobs": {
  "K": 20,
  "M": 100,
  "omega": 1.0,
  "sampler": "ddim",
  "seed": 0,
  "selector": "nms",
  "steps": 10
 },
 "layers": {
  "attention": true,
  "colour_bar": true,
  "density": false,
  "history": true,
  "kept": true,
  "lanes": true,
  "legend": true,
  "neighbours": true,
  "omega": true,
  "samples": true,
  "suppressed": true,
  "truth": true
 },
 "panels": {
  "export": false,
  "failures": true,
  "open": true,
  "scorer": false,
  "timeline": true
 },
 "source": {
  "edited_scene": {
   "agents": [
    {
     "id": 1,
     "track": [
      [
       19,
       19.7,
       6.874482553384116
      ],
      [
       20,
       19.23154404003087,
       7.100804279254293
      ],
      [
       21,
       18.74926257937857,
       7.325047118121843
      ],
      [
       22,
       17.0,
       8.5
      ],
      [
       23,
       17.727625037997214,
       7.766673435089411
      ],
      [
       24,
       17.224513923260115,
       7.990438819521646
      ],
      [
       25,
       16.71363289657867,
       8.202079223489338
      ],
      [
       26,
       16.19217556088173,
       8.407000968024269
      ],
      [
       27,
       15.691753116698125,
       8.623816531373212
      ],
      [
       28,
       15.194394775895752,
       8.842516537702213
      ],
      [
       29,
       14.69547111801527,
       9.080111717009126
      ],
      [
       30,
       14.201822384144155,
       9.313598224441154
      ],
      [
       31,
       13.717128152087358,
       9.555527593237214
      ],
      [
       32,
       13.234920868393727,
       9.802657622184306
      ],
      [
       33,
       12.748648645195933,
       10.047689001673477
      ],
      [
       34,
       12.259212286271891,
       10.30208049630311
      ],
      [
       35,
       11.76908080841152,
       10.578314055861133
      ],
      [
       36,
       11.280078329514055,
       10.849445012956533
      ],
      [
       37,
       10.776086772285018,
       10.92605657090828
      ],
      [
       38,
       10.272541969332948,
       10.8286228194083
      ]
     ],
     "type": "pedestrian"
    },
    {
     "id": 2,
     "track": [
      [
       21,
       19.7,
       7.674482553384117
      ],
      [
       22,
       19.240974247287888,
       7.882427716284974
      ],
      [
       23,
       18.791592100775848,
       8.095360833146538
      ],
      [
       24,
       18.32764843837957,
       8.307889256821626
      ],
      [
       25,
       17.82984407812924,
       8.538794040575445
      ],
      [
       26,
       17.3281486135299,
       8.759667247672617
      ]
     ],
     "type": "pedestrian"
    },
    {
     "id": 4,
     "track": [
      [
       23,
       19.7,
       7.3571282926922
      ],
      [
       24,
       19.19089740643855,
       7.413256926861295
      ],
      [
       25,
       18.652791860033293,
       7.424629335144852
      ],
      [
       26,
       18.105339243735006,
       7.436901682346713
      ]
     ],
     "type": "pedestrian"
    },
    {
     "id": 5,
     "track": [
      [
       24,
       19.7,
       8.1571282926922
      ],
      [
       25,
       19.21399165044726,
       8.222113055824833
      ],
      [
       26,
       18.738086136405144,
       8.301942679452457
      ]
     ],
     "type": "pedestrian"
    },
    {
     "id": 7,
     "track": [
      [
       19,
       12.0,
       3.0
      ],
      [
       20,
       12.428571428571429,
       3.4285714285714284
      ],
      [
       21,
       12.857142857142858,
       3.857142857142857
      ],
      [
       22,
       13.285714285714286,
       4.285714285714286
      ],
      [
       23,
       13.714285714285714,
       4.714285714285714
      ],
      [
       24,
       14.142857142857142,
       5.142857142857143
      ],
      [
       25,
       14.571428571428571,
       5.571428571428571
      ],
      [
       26,
       15.0,
       6.0
      ]
     ],
     "type": "pedestrian"
    }
   ],
   "dt": 0.4,
   "format": "dice-scene",
   "frame_step": 1,
   "lanes": [],
   "name": "pedestrians-1-edited",
   "version": 1
  },
  "index": 0,
  "model": "assets/models/tiny.safetensors",
  "scene": "assets/scenes/pedestrians.json"
 },
 "timeline": {
  "follow": 5,
  "ghost": true,
  "loop": true,
  "playing": false,
  "position": 11,
  "speed": 2.0,
  "x0": true
 },
 "version": 1
}
JSON
echo "corpus written under $corpus"
