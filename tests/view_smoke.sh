#!/bin/sh
# Smoke test of dice-view: under Xvfb, open the bundled scene and model, advance steps, toggle
# panels and layers, take screenshots, quit; then check the process exited 0 and every
# screenshot has the window's size and is not blank. Exit 77 (CTest: skipped) without xvfb-run.
# usage: view_smoke.sh DICE_VIEW PNG_CHECK SOURCE_DIR OUT_DIR DICE
set -u
viewer=$1 check=$2 src=$3 out=$4 dice=$5
if ! command -v xvfb-run >/dev/null 2>&1; then
  echo "SKIP: xvfb-run is not installed (Debian: apt-get install xvfb xauth); dice-view needs an X display"
  exit 77
fi
rm -rf "$out" && mkdir -p "$out"
# Under the sanitizer build the GL stack's own exit-time allocations are not ours to report.
# Mesa's DRI driver is unloaded before LeakSanitizer runs, so some of its stacks have no module
# name to suppress: leak checking is off for this one process (ASan's other checks stay on;
# core and CLI tests keep leak checking).
export LSAN_OPTIONS="${LSAN_OPTIONS:+$LSAN_OPTIONS:}suppressions=$src/tests/lsan.supp:print_suppressions=0"
export ASAN_OPTIONS="${ASAN_OPTIONS:+$ASAN_OPTIONS:}detect_leaks=0"
script="step 3; toggle x0; toggle ghost; follow 5; screenshot $out/steps.png;
step selected; panel scorer; replay 12; screenshot $out/scorer.png;
replay off; highlight 3; density endpoints; colour-scale robust; screenshot $out/attention.png;
density off; highlight off; colour-scale rank; hide scorer; evaluate limit 6; screenshot $out/failures.png;
compare-set steps 5; compare-set omega 2; compare on; step 3; screenshot $out/compare.png;
export png $out/compare_view.png; compare off; step selected;
export png $out/view.png; export svg $out/view.svg; export panel $out/panel.png; export trace $out/trace.json;
export video $out/timeline.avi;
set precision bf16; export panel $out/panel_bf16.png; set precision fp32;
edit-point 3 17.0 8.5; add-neighbour 12 3 15 6; remove-neighbour 6; step selected; screenshot $out/edited.png;
export panel $out/edited_panel.png;
save-state $out/state.json; load-state $out/state.json; reset-scene; quit"
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --model "$src/assets/models/tiny.safetensors" \
  --scene "$src/assets/scenes/pedestrians.json" --window-size 1200x800 --script "$script"
status=$?
if [ $status -ne 0 ]; then
  echo "FAIL: dice-view exited with $status"
  exit 1
fi
for shot in steps scorer attention failures compare edited; do
  "$check" "$out/$shot.png" 1200 800 || exit 1
done
for f in view.svg trace.json state.json compare_view.png timeline.avi; do
  [ -s "$out/$f" ] || { echo "FAIL: $out/$f was not written"; exit 1; }
done
# The viewer's panel export and `dice render` share one renderer: the same bytes.
"$dice" render --model "$src/assets/models/tiny.safetensors" --scene "$src/assets/scenes/pedestrians.json" \
  --index 0 --samples 100 --steps 10 --sampler ddim --seed 0 --k 20 --select nms --omega 1 \
  --layout panel --view world --out "$out/panel_cli.png" >/dev/null || exit 1
cmp "$out/panel.png" "$out/panel_cli.png" || { echo "FAIL: panel export differs from dice render"; exit 1; }
# The viewer's video export is `dice render --layout video` of the same prediction (the script
# toggled x̂0 on, so the per-step frames show x̂0).
"$dice" render --model "$src/assets/models/tiny.safetensors" --scene "$src/assets/scenes/pedestrians.json" \
  --index 0 --samples 100 --steps 10 --sampler ddim --seed 0 --k 20 --select nms --omega 1 \
  --layout video --view world --x0 --out "$out/timeline_cli.avi" >/dev/null || exit 1
cmp "$out/timeline.avi" "$out/timeline_cli.avi" || { echo "FAIL: video export differs from dice render"; exit 1; }
# The colour scale of the view state is the one `dice render --colour-scale` draws.
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --model "$src/assets/models/tiny.safetensors" \
  --scene "$src/assets/scenes/pedestrians.json" --window-size 1200x800 \
  --script "colour-scale robust; step selected; export panel $out/panel_robust.png; quit" >/dev/null 2>&1 ||
  { echo "FAIL: dice-view with colour-scale robust"; exit 1; }
"$dice" render --model "$src/assets/models/tiny.safetensors" --scene "$src/assets/scenes/pedestrians.json" \
  --index 0 --samples 100 --steps 10 --sampler ddim --seed 0 --k 20 --select nms --omega 1 \
  --layout panel --view world --colour-scale robust --out "$out/panel_robust_cli.png" >/dev/null || exit 1
cmp "$out/panel_robust.png" "$out/panel_robust_cli.png" ||
  { echo "FAIL: the robust-scale panel export differs from dice render --colour-scale robust"; exit 1; }
cmp -s "$out/panel_robust.png" "$out/panel.png" && { echo "FAIL: the colour scale changed nothing"; exit 1; }
# The precision knob reaches the prediction as --precision does (fp32 where the CPU lacks BF16).
"$dice" render --model "$src/assets/models/tiny.safetensors" --scene "$src/assets/scenes/pedestrians.json" \
  --index 0 --samples 100 --steps 10 --sampler ddim --seed 0 --k 20 --select nms --omega 1 \
  --precision bf16 --layout panel --view world --out "$out/panel_bf16_cli.png" >/dev/null 2>&1 || exit 1
cmp "$out/panel_bf16.png" "$out/panel_bf16_cli.png" || { echo "FAIL: bf16 panel export differs from dice render --precision bf16"; exit 1; }
# An edited window (history point moved, neighbour added and removed) is exported as a scene
# file beside the figure; `dice render` on that scene draws the same bytes.
[ -s "$out/edited_panel.scene.json" ] || { echo "FAIL: the edited scene was not written"; exit 1; }
"$dice" render --model "$src/assets/models/tiny.safetensors" --scene "$out/edited_panel.scene.json" \
  --agent 1 --index 0 --samples 100 --steps 10 --sampler ddim --seed 0 --k 20 --select nms --omega 1 \
  --layout panel --view world --out "$out/edited_cli.png" >/dev/null || exit 1
cmp "$out/edited_panel.png" "$out/edited_cli.png" || { echo "FAIL: edited panel differs from dice render"; exit 1; }
cmp -s "$out/edited_panel.png" "$out/panel.png" && { echo "FAIL: the edit did not change the prediction"; exit 1; }
# The saved state records the model, the scene, the window and the edits: --state alone
# reopens the edited window (the same panel bytes), and a failed Open keeps what is shown.
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --state "$out/state.json" --window-size 1200x800 \
  --script "export panel $out/restored_panel.png; open-scene $out/missing.json;
            save-state $out/after_failed_open.json; quit"
status=$?
[ $status -eq 0 ] || { echo "FAIL: dice-view --state exited with $status"; exit 1; }
cmp "$out/edited_panel.png" "$out/restored_panel.png" ||
  { echo "FAIL: --state alone did not reopen the edited window"; exit 1; }
grep -q '"scene": ".*pedestrians.json"' "$out/after_failed_open.json" ||
  { echo "FAIL: a failed Open changed the recorded source"; exit 1; }
grep -q '"edited_scene"' "$out/after_failed_open.json" ||
  { echo "FAIL: a failed Open dropped the edits"; exit 1; }
# Without --model a scene with lanes opens with the bundled map model, a scene without with ETH's.
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --scene "$src/assets/scenes/road.json" \
  --window-size 800x600 --script "save-state $out/road_default.json; quit"
status=$?
[ $status -eq 0 ] || { echo "FAIL: dice-view on the road scene exited with $status"; exit 1; }
grep -q '"model": ".*tiny-road.safetensors"' "$out/road_default.json" ||
  { echo "FAIL: the road scene did not open with assets/models/tiny-road.safetensors"; exit 1; }
# The hand-written minimal trace of docs/trace.md opens without a model; its panel export
# writes the shown trace beside the figure, and `dice render --trace` of that draws the same
# bytes; a saved state reopens the trace (the same panel again).
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --trace "$src/tests/data/open_trace_minimal.json" \
  --window-size 1200x800 --script "screenshot $out/trace_minimal.png; set K 2;
  export panel $out/trace_panel.png; save-state $out/trace_state.json; quit"
status=$?
[ $status -eq 0 ] || { echo "FAIL: dice-view --trace exited with $status"; exit 1; }
"$check" "$out/trace_minimal.png" 1200 800 || exit 1
[ -s "$out/trace_panel.trace.json" ] || { echo "FAIL: the panel export wrote no trace beside it"; exit 1; }
"$dice" render --trace "$out/trace_panel.trace.json" --layout panel --view world \
  --out "$out/trace_panel_cli.png" >/dev/null || exit 1
cmp "$out/trace_panel.png" "$out/trace_panel_cli.png" ||
  { echo "FAIL: a trace's panel export differs from dice render --trace"; exit 1; }
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --state "$out/trace_state.json" \
  --window-size 1200x800 --script "export panel $out/trace_restored.png; quit"
cmp "$out/trace_panel.png" "$out/trace_restored.png" ||
  { echo "FAIL: --state did not reopen the trace as it was"; exit 1; }
# A prediction set (docs/predictions.md) without a model: dice eval writes the test model's
# samples of the bundled scene's first 40 windows; the viewer lists them, the failure finder
# evaluates the set sorted by minFDE and its worst row opens; the panel export of that window is
# what `dice render --trace` draws from the trace written beside it; a failed open-predictions
# keeps the set; --state reopens the same window (the same panel bytes).
"$dice" eval --model "$src/assets/models/tiny.safetensors" --scene "$src/assets/scenes/pedestrians.json" \
  --limit 40 --write-predictions "$out/set.safetensors" --json "$out/set_model.json" >/dev/null ||
  { echo "FAIL: dice eval --write-predictions"; exit 1; }
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --predictions "$out/set.safetensors" \
  --window-size 1200x800 --probe "$out/set_probe.json" --script "agent 4; panel failures;
  evaluate sort minfde; failure-row 0; step selected; screenshot $out/set_failures.png;
  export panel $out/set_panel.png; open-predictions $out/missing.safetensors;
  save-state $out/set_state.json; quit"
status=$?
[ $status -eq 0 ] || { echo "FAIL: dice-view --predictions exited with $status"; exit 1; }
"$check" "$out/set_failures.png" 1200 800 || exit 1
python3 - "$out/set_probe.json" <<'EOF_PY' || exit 1
import json, sys
s = json.load(open(sys.argv[1]))["status"]
f = s["failures"]
worst = f["shown"][0] if f["shown"] else {}
values = [r["min_fde"] for r in f["shown"]]
problems = []
if s["source_kind"] != "set" or s["set"]["windows"] != 40 or s["windows"] != 40:
    problems.append(f"source {s['source_kind']}, set {s['set']}, windows {s['windows']}")
if f["rows"] != 40 or f["source"] != "set" or f["sort"] != "minFDE" or values != sorted(values, reverse=True):
    problems.append(f"failure table {f['rows']} rows from {f['source']} by {f['sort']}: {values}")
if s["window"] != worst.get("window") or s["window_identity"]["frame"] != worst.get("frame"):
    problems.append(f"failure-row 0 opened window {s['window']} {s['window_identity']}, not {worst}")
if not any("missing.safetensors" in m for m in s["messages"]) or not s["model_free"]:
    problems.append(f"the failed open-predictions: messages {s['messages']}")
if problems:
    print("FAIL: the prediction set in the viewer: " + "; ".join(problems))
    sys.exit(1)
EOF_PY
grep -q '"predictions": ".*set.safetensors"' "$out/set_state.json" ||
  { echo "FAIL: the saved state does not record the prediction set"; exit 1; }
[ -s "$out/set_panel.trace.json" ] || { echo "FAIL: the set's panel export wrote no trace beside it"; exit 1; }
"$dice" render --trace "$out/set_panel.trace.json" --layout panel --view world \
  --out "$out/set_panel_cli.png" >/dev/null || exit 1
cmp "$out/set_panel.png" "$out/set_panel_cli.png" ||
  { echo "FAIL: a set window's panel export differs from dice render --trace"; exit 1; }
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --state "$out/set_state.json" \
  --window-size 1200x800 --script "export panel $out/set_restored.png; quit"
cmp "$out/set_panel.png" "$out/set_restored.png" ||
  { echo "FAIL: --state did not reopen the set's window as it was"; exit 1; }
# Compare: the model on the bundled scene as A and the set as B on the same window (B has no
# per-step states, so it shows its selection while A is at a step); on a window the set does not
# hold, B says so and is not drawn.
for case in 3:same 300:none; do
  index=${case%%:*} kind=${case##*:}
  xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --model "$src/assets/models/tiny.safetensors" \
    --scene "$src/assets/scenes/pedestrians.json" --window-size 1200x800 --probe "$out/cmp_probe_$kind.json" \
    --script "agent $index; compare-predictions $out/set.safetensors; compare on; step 3;
    screenshot $out/compare_set_$kind.png; quit"
  status=$?
  [ $status -eq 0 ] || { echo "FAIL: dice-view with compare-predictions exited with $status"; exit 1; }
  python3 - "$out/cmp_probe_$kind.json" "$kind" <<'EOF_PY' || exit 1
import json, sys
s = json.load(open(sys.argv[1]))["status"]
c = s["compare"]
if sys.argv[2] == "same":
    ok = (c["comparing"] and c["b_source"] == "set" and c["b_identity"] == s["window_identity"]
          and c["b_model_free"] and c["b_position"] == 1 and c["b_window"] >= 0 and not c["b_note"])
else:
    ok = not c["comparing"] and c["b_window"] == -1 and "has no window" in c["b_note"]
if not ok or s["messages"]:
    print(f"FAIL: compare with a set on side B ({sys.argv[2]}): {c}, A {s['window_identity']}, "
          f"messages {s['messages']}")
    sys.exit(1)
EOF_PY
  "$check" "$out/compare_set_$kind.png" 1200 800 || exit 1
done
# A broken scene must open as a message in the window, not crash.
printf '{"version": 1, "agents": [' > "$out/broken.json"
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer" --model "$src/assets/models/tiny.safetensors" \
  --scene "$out/broken.json" --window-size 800x600 --script "screenshot $out/broken.png; quit"
status=$?
if [ $status -ne 0 ]; then
  echo "FAIL: dice-view exited with $status on a broken scene"
  exit 1
fi
"$check" "$out/broken.png" 800 600 || exit 1
echo "dice-view smoke test passed"
