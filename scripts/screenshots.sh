#!/usr/bin/env bash
# Regenerates every figure in screenshots/ that the README shows: the render/ figures (Fig. 2
# step grid, NMS panel, a video frame and the video) from the paper-size ETH model, then the
# viewer's scripted screenshots under Xvfb when xvfb-run is there. Builds first if needed.
# The ETH test split is used when the data is found ($DICE_DATA, else ../shared/data/eth_ucy
# next to the checkout); otherwise the bundled pedestrians scene.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -f build/build.ninja ]; then cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release; fi
cmake --build build -j "$(nproc)" --target dice dice-view
DICE=build/app/dice
MODEL=assets/models/eth.safetensors
SAMPLING=(--samples 100 --steps 10 --k 20 --select nms --omega 0.5 --seed 0)
WORK=out/screenshots
mkdir -p "$WORK" screenshots

DATA="${DICE_DATA:-../shared/data/eth_ucy}"
if [ -d "$DATA/all_data" ]; then
  SOURCE=(--data "$DATA" --fold eth --split test)
  ROWS=(0 150 350)   # walking agents with 4, 12 and 2 neighbours
  PANEL_ROW=150
else
  echo "screenshots: no ETH/UCY data at $DATA; using the bundled pedestrians scene"
  SOURCE=(--scene assets/scenes/pedestrians.json)
  ROWS=(0 40 60)
  PANEL_ROW=40
fi
traces=()
for i in "${ROWS[@]}"; do
  "$DICE" predict --model "$MODEL" "${SOURCE[@]}" --index "$i" "${SAMPLING[@]}" \
    --json "$WORK/trace_$i.json" > /dev/null
  traces+=("$WORK/trace_$i.json")
done
panel_trace="$WORK/trace_$PANEL_ROW.json"  # one of the rows

# Fig. 2: y_η at η' = 10 … 1, then scored, then selected; one row per agent.
"$DICE" render --trace "$(IFS=,; echo "${traces[*]}")" --layout steps --width 1920 \
  --out screenshots/fig2_steps.png
"$DICE" render --trace "$panel_trace" --layout panel --width 1200 --height 900 \
  --out screenshots/panel_nms.png
# The video, and one of its frames: the video's frame at trace step 6 (η' = 4) is exactly this
# panel at the same size.
"$DICE" render --trace "$panel_trace" --layout video --width 960 --height 720 --fps 2 --hold 4 \
  --out screenshots/steps.avi
"$DICE" render --trace "$panel_trace" --layout panel --step 6 --width 960 --height 720 \
  --out screenshots/video_frame.png

# The map branch: the bundled road scene with the map model (its recorded selection), a vehicle
# approaching a junction with turn lanes.
"$DICE" predict --model assets/models/tiny-road.safetensors --scene assets/scenes/road.json \
  --index 1300 --samples 100 --steps 10 --k 20 --seed 0 --json "$WORK/trace_road.json" > /dev/null
"$DICE" render --trace "$WORK/trace_road.json" --layout panel --width 1200 --height 900 \
  --out screenshots/road_panel.png

# Another sampler's reverse process: the example's stand-in flow-matching loop recorded with
# dice_torch's recorder (python/examples/record_flow.py, docs/recording.md), drawn from its trace.
# dice_torch from this checkout (python/), installed or not.
if /usr/bin/python3 -c 'import torch, numpy' 2>/dev/null; then
  PYTHONPATH="$PWD/python${PYTHONPATH:+:$PYTHONPATH}" /usr/bin/python3 python/examples/record_flow.py \
    "$WORK/flow_trace.json"
  "$DICE" render --trace "$WORK/flow_trace.json" --layout steps --out screenshots/flow_steps.png
fi

# The viewer's scripted screenshots (the commands in docs/viewer.md). The five fold models record
# k-medoids; these show the paper's NMS (ω = 0.5 m), as the figures above do.
if command -v xvfb-run > /dev/null; then
  xvfb-run -a -s "-screen 0 1700x1100x24" build/app/dice-view --index 40 \
    --window-size 1600x1000 --script "set selector nms; set omega 0.5; step 4; toggle ghost; follow 7; hover 7;
    screenshot screenshots/view_canvas.png; hover off; step selected; panel scorer; replay 14;
    highlight 3; screenshot screenshots/view_scorer.png; replay off; hide scorer;
    highlight off; evaluate limit 40 stride 25; screenshot screenshots/view_failures.png; quit"
  xvfb-run -a -s "-screen 0 1700x1100x24" build/app/dice-view \
    --model assets/models/eth.safetensors --index 40 --window-size 1600x1000 --script "
    set selector nms; set omega 0.5; compare-model assets/models/tiny-eth.safetensors; compare on; step selected;
    screenshot screenshots/view_compare.png; compare off; toggle edit; edit-point 4 6.8 9.4;
    add-neighbour 2 7 4.5 9.5; step selected; screenshot screenshots/view_edit.png; quit"
  xvfb-run -a -s "-screen 0 1700x1100x24" build/app/dice-view --index 40 \
    --window-size 1600x1000 --script "set selector nms; set omega 0.5; step selected; panel scorer;
    highlight 3; screenshot screenshots/view_attention.png; highlight off; step 5; density endpoints;
    colour-scale robust; screenshot screenshots/view_density.png; quit"
  # The same samples under NMS (A) and uniform k-medoids (B), each side with its minFDE.
  xvfb-run -a -s "-screen 0 1700x1100x24" build/app/dice-view --index 40 \
    --window-size 1600x1000 --script "set selector nms; compare on; compare-set selector kmedoids;
    step selected; screenshot screenshots/view_compare_selectors.png; quit"
  # The failure finder, the scorer tab and the road scene at a large and a small window.
  for size in 1600x1000 900x650; do
    xvfb-run -a -s "-screen 0 1700x1100x24" build/app/dice-view --index 40 --window-size "$size" \
      --script "step selected; panel scorer; highlight 3; screenshot screenshots/view_scorer_$size.png;
      hide scorer; evaluate limit 40 stride 9; screenshot screenshots/view_failures_$size.png; quit"
    xvfb-run -a -s "-screen 0 1700x1100x24" build/app/dice-view \
      --model assets/models/tiny-road.safetensors --scene assets/scenes/road.json --index 1300 \
      --window-size "$size" --script "step selected; screenshot screenshots/view_road_$size.png; quit"
  done
  if [ -f "$WORK/flow_trace.json" ]; then
    # The recorded flow opened without a model, beside the paper-size ETH model on the same
    # recorded window.
    xvfb-run -a -s "-screen 0 1700x1100x24" build/app/dice-view --trace "$WORK/flow_trace.json" \
      --window-size 1600x1000 --script "compare-model assets/models/eth.safetensors; compare on;
      step 6; screenshot screenshots/view_trace.png; quit"
  fi
  if [ -d "$DATA/all_data" ] && /usr/bin/python3 -c 'import torch, numpy' 2>/dev/null; then
    # The example flow-matching predictor's prediction set of ETH test (docs/predictions.md),
    # its failure finder by regret and its worst window.
    PYTHONPATH="$PWD/python${PYTHONPATH:+:$PYTHONPATH}" /usr/bin/python3 python/examples/flow_mlp.py \
      sample --data "$DATA" --fold eth --split test --with-steps \
      --weights assets/models/flow_mlp_eth.safetensors --out "$WORK/flow_eth_test.safetensors"
    xvfb-run -a -s "-screen 0 1700x1100x24" build/app/dice-view \
      --predictions "$WORK/flow_eth_test.safetensors" --window-size 1600x1000 --script "
      evaluate sort regret; failure-row 0; step selected; screenshot screenshots/view_predictions.png; quit"
  fi
else
  echo "screenshots: xvfb-run not found; the viewer's screenshots were left as they are"
fi
ls -l screenshots
