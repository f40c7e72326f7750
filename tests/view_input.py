#!/usr/bin/python3
"""dice-view driven by real X input: xdotool moves the pointer, clicks and types into the
running viewer under Xvfb, as a user would (no --script, which turns the mouse off). The viewer's
--probe file says where its widgets are and what its view state is, so each step checks the
effect the input should have had, and that the process is still alive.

usage: view_input.py DICE_VIEW PNG_CHECK SOURCE_DIR OUT_DIR DICE [DATA_DIR]
Run under xvfb-run (tests/view_input.sh does); exits 77 when xdotool is missing.
"""
import json
import os
import shutil
import subprocess
import sys
import time

import xdrive

viewer, png_check, src, out, dice = sys.argv[1:6]
data_dir = sys.argv[6] if len(sys.argv) > 6 else ""
if not shutil.which("xdotool"):
    print("SKIP: xdotool is not installed (Debian: apt-get install xdotool)")
    sys.exit(77)

# A prediction set (docs/predictions.md) for step 6d: the test model's samples of 30 windows of
# the ETH test split, or of the bundled scene without the data, written by dice eval.
os.makedirs(out, exist_ok=True)
set_path = os.path.join(out, "windows.dpred.safetensors")
set_source = (["--data", data_dir, "--fold", "eth", "--split", "test"] if data_dir
              else ["--scene", os.path.join(src, "assets/scenes/pedestrians.json")])
made = subprocess.run([dice, "eval", "--model", os.path.join(src, "assets/models/tiny.safetensors"),
                       *set_source, "--limit", "30", "--write-predictions", set_path,
                       "--json", os.path.join(out, "windows_model.json")],
                      capture_output=True, text=True)
if made.returncode != 0:
    print(f"FAIL [make a prediction set]: dice eval exited with {made.returncode}: {made.stderr}")
    sys.exit(1)

state_path = os.path.join(out, "exit_state.json")
if os.path.exists(state_path):
    os.remove(state_path)
W, H = 1400, 900
viewer_run = xdrive.Viewer(
    [viewer, "--model", os.path.join(src, "assets/models/tiny.safetensors"),
     "--scene", os.path.join(src, "assets/scenes/pedestrians.json"),
     "--save-state-on-exit", state_path], out, W, H, png_check)
proc, env = viewer_run.proc, viewer_run.env
(fail, alive, probe, wait_for, idle, xdo, widget, click_at, click, key, frames_pass, type_into,
 screenshot, state) = (viewer_run.fail, viewer_run.alive, viewer_run.probe, viewer_run.wait_for,
                       viewer_run.idle, viewer_run.xdo, viewer_run.widget, viewer_run.click_at,
                       viewer_run.click, viewer_run.key, viewer_run.frames_pass,
                       viewer_run.type_into, viewer_run.screenshot, viewer_run.state)


# The window appears and the first prediction arrives.
viewer_run.step = "open the viewer"
p = wait_for(idle, "the first prediction")
viewer_run.focus()

# 1. Open a fold (or, without the data, the bundled scene) by typing into the Open panel.
viewer_run.step = "open a source by typing"
if data_dir:
    click("open.dataset")
    p = wait_for(lambda p: "open.data dir" in p["widgets"], "the data dir field")
    type_into("open.data dir", data_dir)
    click("open.Open")
    p = wait_for(lambda p: idle(p) and p["state"]["source"].get("fold") == "eth"
                 and "data_dir" in p["state"]["source"], "the eth test split to open")
else:
    print("note: no ETH/UCY data (DICE_DATA or ../shared/data/eth_ucy): typing the bundled "
          "scene's path instead of opening a fold")
    scene = os.path.join(src, "assets/scenes/pedestrians.json")
    type_into("open.scene", scene)
    click("open.Open")
    p = wait_for(idle, "the scene to open")
    if os.path.realpath(p["state"]["source"].get("scene", "")) != os.path.realpath(scene) \
            or p["status"]["messages"]:
        fail(f"the typed scene did not open: {p['state']['source']} {p['status']['messages']}")
windows = p["status"]["windows"]
if windows < 4:
    fail(f"only {windows} windows opened")

# 2. Pick an agent by clicking its row in the agent list.
viewer_run.step = "pick an agent by clicking"
rows = sorted(int(n.split(".")[-1]) for n in p["widgets"] if n.startswith("agents.row."))
target = rows[min(3, len(rows) - 1)]
before = widget(f"agents.row.{target}", p)
click(f"agents.row.{target}")
p = wait_for(lambda p: idle(p) and p["state"]["source"]["index"] == target,
             f"window {target} to open")
after = widget(f"agents.row.{target}", p)
if abs(after[1] - before[1]) > 1:
    fail(f"the agent list scrolled under the cursor ({before[1]} → {after[1]})")

# 3. Step with the keys: five short presses of → each move one step (at a low frame rate a
# press and release fell between frames and vanished), and a 400 ms press of ↓ opens exactly
# the next agent (it used to repeat at the frame rate).
viewer_run.step = "step with keys"
key("Home")
p = wait_for(lambda p: p["state"]["timeline"]["position"] == 0, "Home to go to step 0")
for _ in range(5):
    key("Right", hold_ms=150)
    time.sleep(0.05)
p = wait_for(lambda p: p["state"]["timeline"]["position"] == 5,
             "five 150 ms presses of → to reach step 5", timeout=20)
index = p["state"]["source"]["index"]
key("Down", hold_ms=400)  # below X's auto-repeat delay (660 ms): one press, one agent
p = wait_for(lambda p: idle(p) and p["state"]["source"]["index"] == index + 1,
             "↓ to open the next window", timeout=30)
time.sleep(0.5)
if state()["source"]["index"] != index + 1:
    fail("one press of ↓ moved more than one agent")
key("x")
p = wait_for(lambda p: p["state"]["timeline"]["x0"] is True, "X to show x̂0", timeout=20)
key("x")
p = wait_for(lambda p: p["state"]["timeline"]["x0"] is False, "X again to hide x̂0", timeout=20)

# 4. Type M: the sampler runs once with the typed value, and K stays what it was.
viewer_run.step = "type M"
K = state()["knobs"]["K"]
type_into("knob.M samples", "200")
p = wait_for(lambda p: idle(p) and p["status"]["M"] == 200, "the prediction with M = 200")
if p["state"]["knobs"]["K"] != K:
    fail(f"typing M = 200 changed K from {K} to {p['state']['knobs']['K']}")
if p["status"]["K"] != K:
    fail(f"the prediction kept {p['status']['K']} samples, not K = {K}")
# S "+" walks the divisors of H only: no error message appears.
click("knob.DDIM steps S.+")
p = wait_for(idle, "the prediction after S +")
if p["status"]["messages"]:
    fail(f"S + gave a message: {p['status']['messages']}")
steps = p["state"]["knobs"]["steps"]
type_into("knob.M samples", "100")
p = wait_for(lambda p: idle(p) and p["status"]["M"] == 100, "the prediction with M = 100")

# 4b. The precision combo: a click opens it, a click on its "bf16" line switches the denoiser to
# bf16 and predicts again; then back to fp32. Without AVX512-BF16 the combo is disabled: a click
# changes nothing.
viewer_run.step = "pick bf16 in the precision combo"
p = probe()
if p["status"]["precision"] != "fp32":
    fail(f"the prediction ran in {p['status']['precision']}, not the default fp32")
click("knob.precision", 0.5, p)
if p["status"]["bf16_available"]:
    for want in ("bf16", "fp32"):
        wait_for(lambda p: f"knob.precision.{want}" in p["widgets"], "the open precision list",
                 timeout=20)
        frames_pass(3)  # a popup's first frame lays it out hidden, at a provisional place
        click(f"knob.precision.{want}")
        p = wait_for(lambda p: idle(p) and p["state"]["knobs"]["precision"] == want
                     and p["status"]["precision"] == want, f"a prediction in {want}")
        if p["status"]["messages"]:
            fail(f"switching to {want} gave a message: {p['status']['messages']}")
        if want == "bf16":
            click("knob.precision", 0.5, p)
else:
    print("note: this CPU has no AVX512-BF16: the precision combo is disabled")
    frames_pass(5)
    if state()["knobs"]["precision"] != "fp32":
        fail("a click on the disabled precision combo changed the precision")

# 4c. The selector combo: k-medoids from its list re-selects the same samples (K kept, no
# message), "weight by score" gives it the scorer's weights at T = 4; then back to NMS.
viewer_run.step = "pick k-medoids in the selector combo"
K = state()["knobs"]["K"]
for want in ("kmedoids", "nms"):
    click("knob.selector")
    wait_for(lambda p: f"knob.selector.{want}" in p["widgets"], "the open selector list",
             timeout=20)
    frames_pass(3)
    click(f"knob.selector.{want}")
    p = wait_for(lambda p: idle(p) and p["state"]["knobs"]["selector"] == want
                 and p["status"]["selector"] == want, f"the selection by {want}")
    if p["status"]["K"] != K or p["status"]["messages"]:
        fail(f"selecting by {want} kept {p['status']['K']} (K = {K}), messages "
             f"{p['status']['messages']}")
    if want == "kmedoids":
        click("knob.medoid weighted")
        p = wait_for(lambda p: p["state"]["knobs"]["medoid_temperature"] == 4
                     and p["status"]["medoid_temperature"] == 4, "weights by score at T = 4",
                     timeout=20)
        click("knob.medoid weighted")
        p = wait_for(lambda p: p["status"]["medoid_temperature"] == 0, "uniform weights again",
                     timeout=20)

# 5. Open the scorer and click a row, on a cell other than the id.
viewer_run.step = "click a scorer row"
click("menu.Panels")
p = wait_for(lambda p: "menu.Panels.Scorer" in p["widgets"], "the Panels menu")
click("menu.Panels.Scorer")
p = wait_for(lambda p: any(n.startswith("scorer.psi.") for n in p["widgets"]), "the scorer table")
cells = [n for n in p["widgets"] if n.startswith("scorer.psi.")]
pick = int(sorted(cells, key=lambda n: widget(n, p)[1])[2].split(".")[-1])
cell_before = widget(f"scorer.psi.{pick}", p)
click(f"scorer.psi.{pick}")
p = wait_for(lambda p: p["state"]["highlight"] == pick,
             f"a click on sample {pick}'s ψ cell to pick it", timeout=20)
frames_pass(3)
p = probe()
cell_after = widget(f"scorer.psi.{pick}", p)
if abs(cell_after[1] - cell_before[1]) > 1:
    fail(f"picking a scorer row moved the table ({cell_before[1]} → {cell_after[1]} px)")
screenshot("scorer")

# 5b. Failed Opens change nothing that is shown: a missing model keeps the window and the pick;
# a missing scene keeps them too, and the typed path stays in its field (and the radio where
# it was), to be corrected rather than typed again.
viewer_run.step = "failed opens"
p = probe()
index, picked = p["state"]["source"]["index"], p["state"]["highlight"]
model_before = p["status"]["fields"]["model"]
kind = p["status"]["fields"]["kind"]


def failed_open(field, path, what):
    """Types a missing path into `field`, presses Open; the view must not move, the text stay."""
    type_into(f"open.{field}", path)
    click("open.Open")
    name = os.path.basename(path)
    wait_for(lambda p: any(name in m for m in p["status"]["messages"]), f"the missing {what}'s "
             "message", timeout=20)
    frames_pass(5)
    p = probe()
    if p["state"]["source"]["index"] != index or p["state"]["highlight"] != picked:
        fail(f"a failed {what} Open moved the view: window {index} → "
             f"{p['state']['source']['index']}, pick {picked} → {p['state']['highlight']}")
    if p["status"]["fields"][field] != path:
        fail(f"a failed {what} Open replaced the typed path by {p['status']['fields'][field]!r}")
    return p


failed_open("model", os.path.join(out, "no such model.safetensors"), "model")
type_into("open.model", model_before)  # back to the model that is open
if kind != 0:
    click("open.scene file")
    wait_for(lambda p: "open.scene" in p["widgets"], "the scene field")
p = failed_open("scene", os.path.join(out, "typo-scene.json"), "scene")
if p["status"]["fields"]["kind"] != 0:
    fail(f"a failed scene Open moved the radio: {p['status']['fields']}")
if kind != 0:
    click("open.dataset")
    wait_for(lambda p: "open.data dir" in p["widgets"], "the data dir field")
expected_messages = set(probe()["status"]["messages"])  # the two failed Opens'


def new_messages(p):
    return [m for m in p["status"]["messages"] if m not in expected_messages]


# 6. The failure finder: evaluate the source, then open a listed agent.
viewer_run.step = "failure finder"
click("menu.Panels")
p = wait_for(lambda p: "menu.Panels.Failure finder" in p["widgets"], "the Panels menu")
click("menu.Panels.Failure finder")
p = wait_for(lambda p: "failures.evaluate" in p["widgets"], "the failure finder")
# A fold's whole test split takes minutes under the sanitizers: the first 16 windows.
type_into("failures.limit", "16", where=0.2)
if probe()["status"]["eval_limit"] != 16:
    fail(f"typed limit 16, the field holds {probe()['status']['eval_limit']}")
p = wait_for(lambda p: "failures.evaluate" in p["widgets"], "the failure finder")
click("failures.evaluate")
p = wait_for(lambda p: p["status"]["evaluated_agents"] > 0 and not p["status"]["evaluating"],
             "the evaluation", timeout=600)
# The table's columns are laid out on the first frame the result shows: each at least as wide as
# its header's text (a header of N characters at this font is wider than 5·N px).
headers = {n[len("failures.header."):]: widget(n, p) for n in p["widgets"]
           if n.startswith("failures.header.")}
if len(headers) < 6:
    fail(f"the failure table shows {len(headers)} headers on its first frame: {sorted(headers)}")
for name, (x0, y0, x1, y1) in headers.items():
    if x1 - x0 < 5 * len(name):
        fail(f"the failure table's column '{name}' is {x1 - x0:.0f} px wide on its first frame")
listed = sorted((n for n in p["widgets"] if n.startswith("failures.row.")),
                key=lambda n: int(n.split(".")[2]))
if not listed:
    fail("the failure finder lists no agent")
worst = int(listed[0].split(".")[-1])
if worst == p["state"]["source"]["index"] and len(listed) > 1:
    listed = listed[1:]
    worst = int(listed[0].split(".")[-1])
base_seed = p["state"]["knobs"]["seed"]
click(listed[0])
p = wait_for(lambda p: idle(p) and p["state"]["source"]["index"] == worst,
             f"the listed window {worst} to open")
# Each window was evaluated with its own seed (dice::window_seed): the row opens that draw.
if p["state"]["knobs"]["seed"] == base_seed:
    fail(f"the failure row opened window {worst} with the split's seed {base_seed}, "
         "not the seed its evaluation drew with")
screenshot("failures")
# Evaluating again after a row opened its window uses the split's seed, not that window's.
row_seed = p["state"]["knobs"]["seed"]
finished = p["status"]["evaluations_finished"]
click("failures.evaluate")
p = wait_for(lambda p: p["status"]["evaluations_finished"] == finished + 1,
             "the second evaluation", timeout=600)
if p["status"]["eval_seed"] != base_seed:
    fail(f"the evaluation after opening a row ran with seed {p['status']['eval_seed']}, not the "
         f"split's {base_seed}")
if p["state"]["knobs"]["seed"] != row_seed:
    fail("evaluating changed the open window's own seed")
complete = p["status"]["evaluated_agents"]

# 6b. A whole-split evaluation shows its ETA and stops on Cancel; the last complete evaluation
# stays listed (a cancelled run's partial rows replace nothing).
viewer_run.step = "cancel an evaluation"
type_into("failures.limit", "0", where=0.2)
if probe()["status"]["eval_limit"] != 0:
    fail(f"typed limit 0, the field holds {probe()['status']['eval_limit']}")
click("failures.evaluate")
p = wait_for(lambda p: "failures.cancel" in p["widgets"] and p["status"]["evaluation_done"] >= 2,
             "the evaluation to start")
click("failures.cancel")
p = wait_for(lambda p: not p["status"]["evaluating"], "Cancel to stop the evaluation", timeout=60)
done = p["status"]["evaluated_agents"]
if done != complete or p["status"]["eval_partial"]:
    fail(f"after Cancel {done} agents are listed (partial: {p['status']['eval_partial']}), not the "
         f"last complete evaluation's {complete}")
if new_messages(p):
    fail(f"Cancel gave a problem message: {new_messages(p)}")

# 6c. A trace of another sampler, without a model: open it by typing its path, step through
# it, change K and ω (the recorded samples are selected anew); the sampler's knobs are disabled
# and their tooltip says why.
viewer_run.step = "open a trace without a model"
trace = os.path.join(src, "tests/data/open_trace_steps.json")
click("open.trace file")
wait_for(lambda p: "open.trace" in p["widgets"], "the trace field")
type_into("open.trace", trace)
click("open.Open")
p = wait_for(lambda p: p["status"]["trace"] and p["status"]["model_free"] and p["status"]["M"] == 12,
             "the trace to open", timeout=30)
if p["status"]["steps"] != 5 or new_messages(p):
    fail(f"the trace opened with {p['status']['steps']} steps, messages {new_messages(p)}")
key("Home")
p = wait_for(lambda p: p["state"]["timeline"]["position"] == 0, "Home to go to step 0")
for _ in range(2):
    key("Right", hold_ms=150)
    time.sleep(0.05)
p = wait_for(lambda p: p["state"]["timeline"]["position"] == 2, "→ twice to reach step 2", timeout=20)
key("End")
p = wait_for(lambda p: p["state"]["timeline"]["position"] == -1 or
             p["state"]["timeline"]["position"] >= 6, "End to reach the selection", timeout=20)
K_before = p["state"]["knobs"]["K"]
click("knob.K", 0.12)
p = wait_for(lambda p: p["state"]["knobs"]["K"] != K_before and p["status"]["K"] == p["state"]["knobs"]["K"],
             "a click on the K slider to select again", timeout=20)
trace_K = p["state"]["knobs"]["K"]
omega_before = p["state"]["knobs"]["omega"]
click("knob.omega", 0.8)
p = wait_for(lambda p: abs(p["state"]["knobs"]["omega"] - omega_before) > 0.5,
             "a click on the ω slider", timeout=20)
if new_messages(p):
    fail(f"reselecting the trace gave a message: {new_messages(p)}")
x0, y0, x1, y1 = widget("knob.sampler group", p)
xdo("mousemove", int(0.5 * (x0 + x1)), int(y0 + 8))
p = wait_for(lambda p: any(n.startswith("tooltip: ") and "without a model" in n for n in p["widgets"]),
             "the disabled sampler knobs' tooltip", timeout=20)
M_before = p["state"]["knobs"]["M"]
click("knob.M samples.+")
frames_pass(5)
if state()["knobs"]["M"] != M_before:
    fail("the disabled M + changed M on a trace opened without a model")
screenshot("trace")

# 6d. A prediction set without a model: open it by typing its path; the agent list lists its
# windows and a click opens one as a trace; the sampler's knobs are disabled as for a trace. The
# failure finder evaluates the set (dice::evaluate_set), sorts it by minFDE, and a click on a
# row opens that window from the set.
viewer_run.step = "open a prediction set"
click("open.prediction set")
wait_for(lambda p: "open.set" in p["widgets"], "the set field")
type_into("open.set", set_path)
click("open.Open")
p = wait_for(lambda p: p["status"]["source_kind"] == "set" and p["status"]["model_free"]
             and (p["status"]["set"] or {}).get("windows") == 30 and p["status"]["window"] == 0,
             "the set to open", timeout=30)
if p["status"]["windows"] != 30 or p["status"]["M"] != 100 or new_messages(p):
    fail(f"the set opened with {p['status']['windows']} windows, M = {p['status']['M']}, "
         f"messages {new_messages(p)}")
rows = sorted(int(n.split(".")[-1]) for n in p["widgets"] if n.startswith("agents.row."))
if len(rows) < 4 or rows[0] != 0:
    fail(f"the agent list shows the set's windows {rows}")
click("agents.row.3")
p = wait_for(lambda p: p["status"]["window"] == 3 and p["state"]["source"]["index"] == 3,
             "a click on the set's window 3 to open it", timeout=20)
first_identity = p["status"]["window_identity"]
x0, y0, x1, y1 = widget("knob.sampler group", p)
xdo("mousemove", int(0.5 * (x0 + x1)), int(y0 + 8))
p = wait_for(lambda p: any(n.startswith("tooltip: ") and "prediction set opened without a model"
                           in n for n in p["widgets"]),
             "the disabled sampler knobs' tooltip for a set", timeout=20)
M_before = p["state"]["knobs"]["M"]
click("knob.M samples.+")
frames_pass(5)
if state()["knobs"]["M"] != M_before:
    fail("the disabled M + changed M on a prediction set")

viewer_run.step = "failure finder on a prediction set"
p = wait_for(lambda p: "failures.evaluate" in p["widgets"] and "failures.set" in p["widgets"],
             "the failure finder with the set's header")
finished = p["status"]["evaluations_finished"]
click("failures.evaluate")
p = wait_for(lambda p: p["status"]["evaluations_finished"] == finished + 1
             and not p["status"]["evaluating"], "the set's evaluation", timeout=300)
f = p["status"]["failures"]
if f["rows"] != 30 or f["source"] != "set" or new_messages(p):
    fail(f"the set's evaluation lists {f['rows']} rows from {f['source']!r}, messages "
         f"{new_messages(p)}")
click("failures.sort.minFDE")
p = wait_for(lambda p: p["status"]["failures"]["sort"] == "minFDE", "the minFDE order", timeout=20)
shown = p["status"]["failures"]["shown"]
values = [r["min_fde"] for r in shown]
if len(shown) < 5 or values != sorted(values, reverse=True):
    fail(f"sorted by minFDE, the first rows read {values}")
frames_pass(3)
p = probe()
listed = sorted((n for n in p["widgets"] if n.startswith("failures.row.")),
                key=lambda n: int(n.split(".")[2]))
pick = next((n for n in listed if int(n.split(".")[-1]) != p["status"]["window"]), None)
if pick is None:
    fail(f"the set's failure table shows no row to open: {listed}")
row = next(r for r in shown if r["window"] == int(pick.split(".")[-1]))
click(pick)
p = wait_for(lambda p: p["status"]["window"] == row["window"] and p["status"]["model_free"]
             and p["status"]["source_kind"] == "set", f"the row's window {row['window']} to open",
             timeout=20)
got = p["status"]["window_identity"]
if (got["scene"], got["agent"], got["frame"]) != (row["scene"], row["agent"], row["frame"]):
    fail(f"the row of {row} opened the window {got}")
if got == first_identity:
    fail("the row opened the window that was already shown")
if new_messages(p):
    fail(f"the set's failure row gave a message: {new_messages(p)}")
set_window = row["window"]
screenshot("set")

# 7. Idle: with nothing to do the viewer sleeps. CPU time from /proc/PID/stat over 5 s.
viewer_run.step = "idle"
xdo("mousemove", 5, H - 5)
time.sleep(1.5)


def cpu_seconds():
    fields = open(f"/proc/{proc.pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


c0, t0 = cpu_seconds(), time.time()
time.sleep(5)
c1, t1 = cpu_seconds(), time.time()
idle_share = (c1 - c0) / (t1 - t0)
print(f"idle CPU: {100 * idle_share:.1f} % of one core over {t1 - t0:.1f} s "
      f"(utime+stime from /proc/{proc.pid}/stat)")
# Not a speed check: a loop that polls and redraws instead of waiting for events keeps a core
# busy (software GL, well over 90 %); waiting, it wakes a few times in 5 s. Half a core is far
# from both, on a fast machine or under the sanitizers.
if idle_share > 0.5:
    fail(f"idle, the viewer used {100 * idle_share:.0f} % of a core: the loop is not waiting")

# 8. Quit with Ctrl+Q; the state written on exit records what was open.
viewer_run.step = "quit"
key("ctrl+q")
try:
    proc.wait(timeout=30)
except subprocess.TimeoutExpired:
    fail("Ctrl+Q did not close the viewer")
if proc.returncode != 0:
    fail(f"dice-view exited with {proc.returncode}")
saved = json.load(open(state_path))
if os.path.realpath(saved["source"].get("predictions", "")) != os.path.realpath(set_path) \
        or saved["source"].get("trace") or saved["source"]["index"] != set_window \
        or saved["knobs"]["M"] != 100 or saved["knobs"]["K"] != trace_K:
    fail(f"the state saved on exit does not match the view: {saved['source']} {saved['knobs']}")
print("PASS: real input (open, click an agent, keys, type M, scorer row, failure finder, "
      "a trace without a model, a prediction set and its failure finder)")
