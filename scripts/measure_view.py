#!/usr/bin/python3
"""The viewer's interaction timings with real X input (docs/performance.md, "The viewer").

Opens a fold's test split in dice-view under Xvfb, then, driving it with xdotool as a user
would: clicks seed + (M = 100, then 200), types seeds, types M 100 ↔ 200, clicks S + / S −,
plays the timeline for a few seconds, and runs the failure finder over the whole split. The
viewer's probe reports, for each knob change, the time from the frame that took the input to
the first frame on screen showing its prediction, and the intervals between frames on screen.
Prints medians and writes every sample to OUT/view_timings.json.

usage: xvfb-run -a -s "-screen 0 1600x1000x24" /usr/bin/python3 scripts/measure_view.py \
           build/app/dice-view DATA_DIR OUT [--fold eth] [--repeats 7] [--precision fp32|bf16]
           [--no-eval]
"""
import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import xdrive  # noqa: E402

parser = argparse.ArgumentParser()
parser.add_argument("viewer")
parser.add_argument("data")
parser.add_argument("out")
parser.add_argument("--fold", default="eth")
parser.add_argument("--model", default=None)
parser.add_argument("--repeats", type=int, default=7)
parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16"))
parser.add_argument("--play-seconds", type=float, default=6)
parser.add_argument("--no-eval", action="store_true")
args = parser.parse_args()
src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
model = args.model or os.path.join(src, "assets/models", args.fold + ".safetensors")
W, H = 1600, 1000
v = xdrive.Viewer([args.viewer, "--model", model, "--data", args.data, "--fold", args.fold,
                   "--split", "test"], args.out, W, H)
results = {"fold": args.fold, "model": os.path.relpath(model, src), "precision": args.precision,
           "window": f"{W}x{H}"}


def changes(p):
    return p["timing"]["change_to_screen_ms"]


def measure(what, act, expect):
    """Runs act() `repeats` times; each must bring a prediction for which expect(p) holds on
    screen. Returns the latencies (ms) the viewer recorded, and the predict_ms of each."""
    v.step = what
    latencies, predicts = [], []
    for i in range(args.repeats):
        n = len(changes(v.probe()))
        act(i)
        p = v.wait_for(lambda p: len(changes(p)) > n and v.idle(p) and expect(p, i),
                       f"{what} #{i} on screen", timeout=60, poll=0.02)
        latencies.append(changes(p)[-1])
        predicts.append(p["timing"]["predict_ms"])
        time.sleep(0.3)
    results[what] = {"change_to_screen_ms": latencies, "predict_ms": predicts}
    print(f"{what}: median {statistics.median(latencies):.0f} ms on screen "
          f"(predict {statistics.median(predicts):.0f} ms), {len(latencies)} changes")
    sys.stdout.flush()


v.step = "open"
p = v.wait_for(v.idle, "the first prediction", timeout=300)
v.focus()
if args.precision == "bf16":
    if not p["status"]["bf16_available"]:
        v.fail("--precision bf16: this CPU has no AVX512-BF16")
    v.click("knob.precision")
    v.wait_for(lambda p: "knob.precision.bf16" in p["widgets"], "the precision list")
    v.frames_pass(3)
    v.click("knob.precision.bf16")
    v.wait_for(lambda p: v.idle(p) and p["status"]["precision"] == "bf16", "bf16")


def seed_of(p):
    return p["state"]["knobs"]["seed"]


def set_m(m):
    v.type_into("knob.M samples", str(m))
    v.wait_for(lambda p: v.idle(p) and p["status"]["M"] == m, f"M = {m}")


for M in (100, 200):
    set_m(M)
    base = seed_of(v.probe())
    measure(f"seed + at M = {M}", lambda i: v.click("knob.seed.+"),
            lambda p, i, base=base: seed_of(p) == base + i + 1 and p["status"]["M"] == M)
    measure(f"typed seed at M = {M}", lambda i: v.type_into("knob.seed", str(1000 + i)),
            lambda p, i: seed_of(p) == 1000 + i and p["status"]["M"] == M)
set_m(100)
measure("typed M 100 ↔ 200", lambda i: v.type_into("knob.M samples", "200" if i % 2 == 0 else "100"),
        lambda p, i: p["status"]["M"] == (200 if i % 2 == 0 else 100))
# An odd number of toggles ends at M = 200: back to 100 for what follows.
if v.probe()["status"]["M"] != 100:
    set_m(100)
measure("S + / S − (10 ↔ 20) at M = 100",
        lambda i: v.click("knob.DDIM steps S.+" if i % 2 == 0 else "knob.DDIM steps S.-"),
        lambda p, i: p["state"]["knobs"]["steps"] == (20 if i % 2 == 0 else 10))
# The changes to S = 20 (even) and back to S = 10 (odd) apart: they sample twice the steps.
both = results["S + / S − (10 ↔ 20) at M = 100"]
for name, part in (("S + to 20 at M = 100", slice(0, None, 2)),
                   ("S − to 10 at M = 100", slice(1, None, 2))):
    results[name] = {k: v_[part] for k, v_ in both.items()}
    print(f"{name}: median {statistics.median(results[name]['change_to_screen_ms']):.0f} ms on "
          f"screen (predict {statistics.median(results[name]['predict_ms']):.0f} ms)")
if v.probe()["state"]["knobs"]["steps"] != 10:
    v.click("knob.DDIM steps S.-")
    v.wait_for(lambda p: v.idle(p) and p["state"]["knobs"]["steps"] == 10, "S = 10")

# Playing: the frame rate at M = 100 while the timeline loops.
v.step = "play"
v.xdo("mousemove", W - 5, H - 5)
time.sleep(0.5)
v.key("space")
v.wait_for(lambda p: p["state"]["timeline"]["playing"], "playing")
time.sleep(1)
start_frame = v.probe()["status"]["frame"]
t0 = time.time()
time.sleep(args.play_seconds)
p = v.probe()
frames, seconds = p["status"]["frame"] - start_frame, time.time() - t0
v.key("space")
intervals = p["timing"]["frame_interval_ms"][-max(1, min(frames, 240)):]
work = p["timing"]["frame_work_ms"][-max(1, min(frames, 240)):]
results["play"] = {"frames": frames, "seconds": seconds, "fps": frames / seconds,
                   "frame_interval_ms": intervals, "frame_work_ms": work}
print(f"playing at M = 100: {frames / seconds:.1f} fps over {seconds:.1f} s "
      f"(median frame interval {statistics.median(intervals):.1f} ms, "
      f"drawing {statistics.median(work):.1f} ms)")

if not args.no_eval:
    v.step = "failure finder"
    v.click("menu.Panels")
    v.wait_for(lambda p: "menu.Panels.Failure finder" in p["widgets"], "the Panels menu")
    v.click("menu.Panels.Failure finder")
    v.wait_for(lambda p: "failures.evaluate" in p["widgets"], "the failure finder")
    p = v.probe()
    if p["status"]["M"] != 100 or p["state"]["knobs"]["steps"] != 10:
        v.fail(f"the failure finder would run at M = {p['status']['M']}, S = "
               f"{p['state']['knobs']['steps']}, not the M = 100, S = 10 of `dice eval`")
    finished = p["status"]["evaluations_finished"]
    v.click("failures.evaluate")
    t0 = time.time()
    p = v.wait_for(lambda p: p["status"]["evaluations_finished"] == finished + 1,
                   "the whole split's evaluation", timeout=1800, poll=0.05)
    seconds = time.time() - t0
    agents = p["status"]["evaluated_agents"]
    results["failure finder"] = {"agents": agents, "seconds": seconds}
    print(f"failure finder: {agents} windows in {seconds:.1f} s ({agents / seconds:.1f} windows/s)")

v.key("ctrl+q")
try:
    v.proc.wait(timeout=30)
except Exception:
    v.proc.kill()
path = os.path.join(args.out, "view_timings.json")
with open(path + ".tmp", "w") as f:
    json.dump(results, f, indent=1)
os.replace(path + ".tmp", path)
print(f"wrote {path}")
