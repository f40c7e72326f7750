"""Recording other samplers as dice traces (dice_torch.recorder, docs/recording.md; CTest:
python_recorder).

- states → world: every frame × kind at scales 1, 0.6 and 2.5 gives the world positions a
  hand computation gives, on histories whose last step is shorter than 1 mm (the heading rule's
  fallback) and that never move (θ = 0); the heading equals `dice predict`'s frame.theta on
  crafted scenes, and the C++ trace's samples.local (agent positions) and y0 (agent
  displacements) recorded as states give its samples.world;
- every bad input to TraceRecorder, record_step and finish is a ValueError of one line naming
  the argument (shapes, M in 1..10000, T the same everywhere, finite values, T_p ≥ 1, options);
- round trip: `dice predict --json` traces (DDIM with and without a future, DDPM, clustering,
  η_DDIM > 0, bf16, lanes of a road scene, a model path with UTF-8, a backslash and a byte
  that is not UTF-8) read with read_trace and written with write_trace are byte-identical;
  recorder traces too; the hand-written open traces read, write and open in dice again;
- the example python/examples/record_flow.py (6 lines marked `# record`) writes a trace that
  `dice render --trace` draws as steps and as a panel (exit 0, a PNG);
- dice_torch.predict.predict_trace (dice's form) matches `dice predict --json` for the tiny
  and ETH models on the bundled scene (parity.compare_traces: the same fields, the
  selection identical, numbers within the free-run bounds), and both its forms open in dice;
- every open-form trace written here is valid against docs/trace.schema.json where jsonschema
  can be imported (else a note says the schema part was skipped).
The first two need no dice binary.
"""
import json
import math
import os
import shutil
import subprocess
import sys
import time

import pytest

np = pytest.importorskip("numpy")
torch = pytest.importorskip("torch")

from checks import SOURCE_DIR  # noqa: E402

from dice_torch import data, recorder  # noqa: E402
from dice_torch.parity import ParityError, compare_traces  # noqa: E402
from dice_torch.predict import predict_trace, sample_from_trace  # noqa: E402
from dice_torch.recorder import RecorderError, TraceRecorder  # noqa: E402
from dice_torch.weights import load_model  # noqa: E402

SOURCE = SOURCE_DIR
TINY = os.path.join(SOURCE, "assets", "models", "tiny.safetensors")
ETH = os.path.join(SOURCE, "assets", "models", "eth.safetensors")
PEDESTRIANS = os.path.join(SOURCE, "assets", "scenes", "pedestrians.json")

try:
    from jsonschema import Draft202012Validator
except ImportError:
    Draft202012Validator = None


def run(cmd, timeout=120):
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout)
    return r.returncode, r.stdout.decode("utf-8", "replace"), r.stderr.decode("utf-8", "replace")


def read_bytes(path):
    with open(path, "rb") as f:
        return f.read()


class Schema:
    """Validates open-form traces against docs/trace.schema.json when jsonschema is there."""

    def __init__(self, source):
        self.validator = None
        self.checked = 0
        if Draft202012Validator is None:
            print("note: jsonschema cannot be imported here (Debian: python3-jsonschema); the "
                  "open traces written by this test are not checked against "
                  "docs/trace.schema.json")
            return
        with open(os.path.join(source, "docs", "trace.schema.json")) as f:
            schema = json.load(f)
        Draft202012Validator.check_schema(schema)
        self.validator = Draft202012Validator(schema)

    def validate(self, checks, path):
        if self.validator is None:
            return
        with open(path) as f:
            errors = list(self.validator.iter_errors(json.load(f)))
        self.checked += 1
        checks.check(not errors, f"{os.path.basename(path)} is valid against docs/trace.schema.json"
              + (f": {errors[0].message[:200]}" if errors else ""))


# ---------------------------------------------------------------- hand computations

def hand_frame(history):
    """Origin = last point; θ = atan2 of the last displacement ≥ 1e-3 m, else 0."""
    h = np.asarray(history, np.float64)
    theta = 0.0
    for k in range(len(h) - 1, 0, -1):
        d = h[k] - h[k - 1]
        if math.hypot(d[0], d[1]) >= 1e-3:
            theta = math.atan2(d[1], d[0])
            break
    return h[-1], theta


def hand_states(world, history, dt, frame, kind, scale):
    """The states a sampler would hold for world positions [M, T, 2]: the inverse of the
    rules of docs/trace.md, "States", written out directly."""
    origin, theta = hand_frame(history)
    c, s = math.cos(theta), math.sin(theta)
    if frame == "agent":
        rel = world - origin
        p = np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], -1)
        start = np.zeros(2)
    else:
        p, start = world, origin
    if kind == "positions":
        out = p
    else:
        prev = np.concatenate([np.broadcast_to(start, (p.shape[0], 1, 2)), p[:, :-1]], axis=1)
        out = p - prev
        if kind == "velocities":
            out = out / dt
    return out * scale


def check_conversions(checks):
    check = checks.check
    rng = np.random.default_rng(3)
    histories = {
        "moving": np.array([[0.0, 0.0], [0.4, 0.1], [0.9, 0.3], [1.3, 0.6]]),
        "last step 0.4 mm (heading from the step before)":
            np.array([[3.0, 1.0], [2.0, 1.5], [1.0, 2.2], [1.0004, 2.2]]),
        "never moves (θ = 0)": np.array([[5.0, -2.0]] * 4),
        "one point (θ = 0)": np.array([[-1.0, 7.0]]),
    }
    dt = 0.4
    for name, history in histories.items():
        origin, theta = hand_frame(history)
        frame = recorder.agent_frame(history)
        check(frame.theta == theta and np.array_equal(frame.origin, origin),
              f"heading rule, {name}: θ = {frame.theta:.6f} (hand {theta:.6f})")
        world = history[-1] + np.cumsum(rng.normal(0.3, 0.4, (5, 12, 2)), axis=1)
        for states_frame in recorder.STATES_FRAMES:
            for kind in recorder.STATES_KINDS:
                for scale in (1.0, 0.6, 2.5):
                    states = hand_states(world, history, dt, states_frame, kind, scale)
                    rec = TraceRecorder(history, dt, states_frame=states_frame,
                                        states_kind=kind, scale=scale)
                    rec.record_step(0.0, states)
                    got = rec.finish(states)
                    err = float(np.abs(got - world).max())
                    check(err < 2e-5, f"{name}: {states_frame} {kind} × {scale} → world "
                          f"(max error {err:.1e} m)")

    # The recipes of docs/recording.md. MID: world-axis velocities of 0.6-scaled coordinates,
    # positions p_t + dt·cumsum(v); the history given in metres (MID's ÷ 0.6).
    history = histories["moving"]
    world = history[-1] + np.cumsum(rng.normal(0.4, 0.3, (6, 12, 2)), axis=1)
    v = np.diff(np.concatenate([np.broadcast_to(history[-1] * 0.6, (6, 1, 2)), world * 0.6],
                               axis=1), axis=1) / dt      # what MID's sampler returns
    rec = TraceRecorder(history, dt, states_frame="world", states_kind="velocities", scale=0.6)
    err = float(np.abs(rec.finish(v) - world).max())
    check(err < 2e-5, f"MID recipe (world velocities, scale 0.6) → world (max error {err:.1e} m)")
    # MoFlow: positions relative to p_t, min–max scaled; undone and p_t added, or (a pure
    # scale) their steps as world displacements with scale = 2/(max − min).
    rel = world - history[-1]
    lo, hi = rel.min(axis=(0, 1)), rel.max(axis=(0, 1))
    x = 2 * (rel - lo) / (hi - lo) - 1                        # MoFlow's [−1, 1]
    rec = TraceRecorder(history, dt, states_frame="world", states_kind="positions")
    err = float(np.abs(rec.finish((x + 1) / 2 * (hi - lo) + lo + history[-1]) - world).max())
    check(err < 2e-5, f"MoFlow recipe (min–max undone, p_t added) → world (max error {err:.1e} m)")
    span = float(np.abs(rel).max())
    x = rel / span                                            # symmetric: a pure scale 2/(2·span)
    rec = TraceRecorder(history, dt, states_frame="world", states_kind="displacements",
                        scale=1.0 / span)
    err = float(np.abs(rec.finish(np.diff(x, axis=1, prepend=0)) - world).max())
    check(err < 2e-5, f"MoFlow recipe (pure scale: steps as displacements, scale 2/(max − min)) "
          f"→ world (max error {err:.1e} m)")


def check_against_cpp_frames(checks, dice, work):
    """Crafted histories through `dice predict`: the C++ heading, and the C++ samples as agent
    positions and as agent displacements through the recorder's rules."""
    check = checks.check
    tracks = {
        "short_last_step": [[f, 2.0 - 0.5 * f, 1.0 + 0.3 * f] for f in range(7)] +
                           [[7, 2.0 - 0.5 * 6 + 0.0006, 1.0 + 0.3 * 6 + 0.0002]],
        "standing": [[f, 4.0, -3.0] for f in range(8)],
        "turning": [[f, math.cos(0.4 * f), math.sin(0.4 * f)] for f in range(8)],
    }
    tiny = load_model(os.path.join(SOURCE, "assets", "models", "tiny.safetensors"))
    for name, track in tracks.items():
        scene = os.path.join(work, f"heading_{name}.json")
        with open(scene, "w") as f:
            json.dump({"format": "dice-scene", "version": 1, "name": name, "dt": 0.4,
                       "frame_step": 1, "agents": [{"id": 1, "track": track}]}, f)
        out = os.path.join(work, f"heading_{name}.trace.json")
        code, text, err = run([dice, "predict", "--model", TINY, "--scene", scene, "--samples",
                               "4", "--steps", "5", "--k", "2", "--json", out])
        if code != 0:
            check(False, f"dice predict on the crafted scene {name}: {err.strip()}")
            continue
        trace = recorder.read_trace(out)
        history = np.array(trace["sample"]["history"], np.float64)
        frame = recorder.agent_frame(history)
        check(frame.theta == float(trace["frame"]["theta"]),
              f"heading rule = dice's make_agent_frame ({name}: θ {frame.theta!r} vs "
              f"{float(trace['frame']['theta'])!r})")
        world = np.array(trace["samples"]["world"], np.float32)
        local = np.array(trace["samples"]["local"], np.float32)
        y0 = np.array(trace["samples"]["y0"], np.float32)
        for states, kind, scale in ((local, "positions", 1.0),
                                    (y0, "displacements", 1.0 / tiny.config.data_scale)):
            got = recorder.states_to_world(states, history, 0.4, "agent", kind, scale)
            err = float(np.abs(got - world).max())
            check(err <= 1e-5 * max(1.0, float(np.abs(world).max())),
                  f"{name}: dice's samples.{'local' if kind == 'positions' else 'y0'} as agent "
                  f"{kind} → its samples.world (max error {err:.1e} m)")


# ---------------------------------------------------------------- validation

def check_validation(checks):
    check = checks.check
    h = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    good = np.zeros((4, 6, 2))

    def rec(**kw):
        return TraceRecorder(**{"history": h, "dt": 0.4, **kw})

    def stepped(**kw):
        r = rec(**kw)
        r.record_step(0.0, good)
        return r

    def finished():
        r = stepped()
        r.finish(good)
        return r

    ragged = [[[0.0, 0.0]] * 6, [[0.0, 0.0]] * 5]
    cases = [
        ("history of shape (3,)", lambda: rec(history=[0.0, 1.0, 2.0]),
         "history: expected shape [n, 2]"),
        ("history [0, 2]", lambda: rec(history=np.zeros((0, 2))),
         "history: expected [n, 2] with 1 ≤ n"),
        ("history [1001, 2]", lambda: rec(history=np.zeros((1001, 2))), "≤ 1000"),
        ("history with NaN", lambda: rec(history=[[0, 0], [math.nan, 0]]), "history: expected finite"),
        ("history of strings", lambda: rec(history=[["a", "b"]]), "history: expected numbers"),
        ("dt 0", lambda: rec(dt=0), "dt: expected a number in [1e-9, 1e9]"),
        ("dt NaN", lambda: rec(dt=math.nan), "dt: expected a number in [1e-9, 1e9]"),
        ("dt a string", lambda: rec(dt="0.4"), "dt: expected a number"),
        ("future [6, 3]", lambda: rec(future=np.zeros((6, 3))), "future: expected shape [n, 2]"),
        ("a neighbour history of 2 points", lambda: rec(neighbours=[(1, np.zeros((2, 2)), [1, 1])]),
         "neighbours[0] history: expected shape [3, 2]"),
        ("a neighbour valid flag 2", lambda: rec(neighbours=[(1, np.zeros((3, 2)), [1, 2, 0])]),
         "neighbours[0] valid: expected shape [3] of 0/1"),
        ("a neighbour without valid", lambda: rec(neighbours=[(1, np.zeros((3, 2)))]),
         "neighbours[0]: expected (id, history [T_p, 2], valid [T_p])"),
        ("a neighbour id 1.5", lambda: rec(neighbours=[(1.5, np.zeros((3, 2)), [1, 1, 1])]),
         "neighbours[0] id: expected an integer"),
        ("a lane of one point", lambda: rec(lanes=[(1, [[0.0, 0.0]])]),
         "lanes[0] points: expected [n, 2] with 2 ≤ n"),
        ("states_frame 'body'", lambda: rec(states_frame="body"),
         "states_frame: expected one of world, agent"),
        ("states_kind 'accelerations'", lambda: rec(states_kind="accelerations"),
         "states_kind: expected one of positions, displacements, velocities"),
        ("scale −1", lambda: rec(scale=-1), "scale: expected a number in [1e-9, 1e9]"),
        ("frame 10^13", lambda: rec(frame=10 ** 13), "frame: expected an integer in"),
        ("scene 3", lambda: rec(scene=3), "scene: expected a string"),
        ("model_name 3", lambda: rec(model_name=3), "model_name: expected a string"),
        ("y of shape [4, 6]", lambda: rec().record_step(0.0, np.zeros((4, 6))),
         "record_step: y: expected shape [M, T, 2]"),
        ("y with M = 0", lambda: rec().record_step(0.0, np.zeros((0, 6, 2))), "1 ≤ M ≤ 10000"),
        ("y with M = 10001", lambda: rec().record_step(0.0, np.zeros((10001, 1, 2))), "1 ≤ M ≤ 10000"),
        ("y with T = 1001", lambda: rec().record_step(0.0, np.zeros((1, 1001, 2))), "1 ≤ T ≤ 1000"),
        ("y ragged", lambda: rec().record_step(0.0, ragged),
         "record_step: y: expected an array of numbers"),
        ("T changing between steps", lambda: stepped().record_step(1.0, np.zeros((4, 5, 2))),
         "record_step: y: expected shape [M, T, 2] = [4, 6, 2] (as in the first array"),
        ("M changing between steps", lambda: stepped().record_step(1.0, np.zeros((3, 6, 2))),
         "[M, T, 2] = [4, 6, 2]"),
        ("x0 of another shape", lambda: rec().record_step(0.0, good, x0=np.zeros((4, 6, 3))),
         "record_step: x0: expected shape"),
        ("y with NaN", lambda: rec().record_step(0.0, np.full((4, 6, 2), math.nan)),
         "record_step: y: expected finite values, found nan at [0, 0, 0]"),
        ("y past float32", lambda: rec().record_step(0.0, np.full((4, 6, 2), 1e39)),
         "record_step: y: expected finite values"),
        ("time 'late'", lambda: rec().record_step("late", good),
         "record_step: time: expected a finite number"),
        ("time inf", lambda: rec().record_step(math.inf, good),
         "record_step: time: expected a finite number"),
        ("label 5", lambda: rec().record_step(0.0, good, label=5),
         "record_step: label: expected a string"),
        ("samples T ≠ the future's", lambda: rec(future=np.zeros((7, 2))).finish(good),
         "finish: samples: expected T = 7 steps (the future's)"),
        ("samples of another shape than the steps", lambda: stepped().finish(np.zeros((4, 7, 2))),
         "finish: samples: expected shape [M, T, 2] = [4, 6, 2]"),
        ("scores [3] for M = 4", lambda: stepped().finish(good, scores=[1, 2, 3]),
         "finish: scores: expected shape [M] = [4]"),
        ("scores with inf", lambda: stepped().finish(good, scores=[1, 2, 3, math.inf]),
         "finish: scores: expected finite values"),
        ("options {'kk': 1}", lambda: stepped().finish(good, options={"kk": 1}),
         "finish: options: unknown key 'kk'"),
        ("options k = 0", lambda: stepped().finish(good, options={"k": 0, "select": "random"}),
         "finish: options['k']: expected an integer in [1, 4]"),
        ("options k = 5 > M", lambda: stepped().finish(good, options={"k": 5, "select": "random"}),
         "finish: options['k']: expected an integer in [1, 4]"),
        ("options select 'kmeans'", lambda: stepped().finish(good, options={"select": "kmeans"}),
         "finish: options['select']: expected one of nms, random, clustering"),
        ("options omega −1", lambda: stepped().finish(good, [1, 2, 3, 4], {"omega": -1}),
         "finish: options['omega']: expected a number in [0, 1000]"),
        ("options cluster_radius 0", lambda: stepped().finish(good, options={"cluster_radius": 0}),
         "finish: options['cluster_radius']: expected a number in (0, 1000]"),
        ("NMS without scores", lambda: stepped().finish(good, options={"select": "nms"}),
         "no scores were given"),
        ("finish twice", lambda: finished().finish(good), "finish: called twice"),
        ("record_step after finish", lambda: finished().record_step(1.0, good),
         "record_step: called after finish"),
        ("to_json before finish", lambda: stepped().to_json(), "to_json: call finish(samples) first"),
    ]
    for what, call, fragment in cases:
        try:
            call()
            check(False, f"refused: {what} (no error)")
        except RecorderError as e:
            message = str(e)
            check(isinstance(e, ValueError) and "\n" not in message and fragment in message,
                  f"refused in one line: {what}: {message}")

    # Accepted: torch tensors of any float dtype, lists, integer arrays, 0-d times.
    r = TraceRecorder(torch.tensor(h, dtype=torch.float64), 0.4, states_kind="displacements")
    r.record_step(torch.tensor(0.5), torch.ones((4, 6, 2), dtype=torch.bfloat16),
                  x0=torch.ones((4, 6, 2), dtype=torch.float16), label="t = 0.5")
    r.record_step(np.float32(0.75), np.ones((4, 6, 2), np.int64))
    world = r.finish(torch.ones((4, 6, 2)).tolist(), scores=torch.arange(4.0))
    check(np.allclose(world[:, -1], [7.0, 6.0]) and r.to_json()["steps"][0]["time"] == 0.5,
          "torch tensors (bf16, f16, f64), lists, ints and 0-d times are accepted")


# ---------------------------------------------------------------- round trips

def check_round_trips(checks, dice, work, schema):
    check = checks.check
    road = os.path.join(work, "road.json")
    code, _, err = run([dice, "synth", "--kind", "road", "--seed", "3", "--out", road])
    check(code == 0, f"dice synth --kind road ({err.strip()})")
    odd_dir = os.path.join(work, "mödel\\dir")
    os.makedirs(odd_dir, exist_ok=True)
    odd_model = os.path.join(odd_dir, os.fsdecode(b"tiny-\xff.safetensors"))
    shutil.copyfile(TINY, odd_model)
    cases = {
        "tiny, DDIM, with a future": (TINY, PEDESTRIANS, ["--index", "40", "--samples", "8"]),
        "tiny, DDIM, no future": (TINY, PEDESTRIANS, ["--index", "100", "--samples", "8"]),
        "eth, DDPM 200": (ETH, PEDESTRIANS, ["--index", "5", "--samples", "3", "--sampler", "ddpm",
                                             "--steps", "200", "--k", "2"]),
        "eth, DDIM η_DDIM 0.5, clustering": (ETH, PEDESTRIANS, [
            "--index", "7", "--samples", "10", "--eta-ddim", "0.5", "--select", "clustering",
            "--radius", "0.5", "--seed", "9"]),
        "tiny, bf16": (TINY, PEDESTRIANS, ["--index", "3", "--samples", "6", "--precision", "bf16"]),
        "tiny, road scene with lanes": (TINY, road, ["--index", "2", "--samples", "6"]),
        "a model path with UTF-8, a backslash and byte 0xff": (odd_model, PEDESTRIANS, [
            "--index", "12", "--samples", "4", "--steps", "5", "--k", "2"]),
    }
    traces = {}
    for n, (what, (model, scene, flags)) in enumerate(cases.items()):
        path = os.path.join(work, f"roundtrip{n}.json")
        code, _, err = run([dice, "predict", "--model", model, "--scene", scene, "--json", path]
                           + flags)
        if code != 0:
            check(False, f"dice predict ({what}): {err.strip()}")
            continue
        doc = recorder.read_trace(path)
        again = os.path.join(work, f"roundtrip{n}.again.json")
        recorder.write_trace(doc, again)
        same = read_bytes(path) == read_bytes(again)
        note = ""
        if what == "tiny, bf16":
            note = (" (precision bf16 ran)" if doc["options"].get("precision") == "bf16"
                    else " (this CPU ran fp32: no precision field)")
        if what.startswith("tiny, road"):
            note = f" ({len(doc['sample']['lanes'])} lanes)"
        check(same, f"read_trace + write_trace of dice predict --json ({what}) is byte-identical"
              f"{note}")
        check(recorder.trace_form(doc) == "dice", f"{what}: read as dice's form")
        traces[what] = (model, path, doc)

    # dice's model.source as written from Python (path_to_json) for the odd path.
    what = "a model path with UTF-8, a backslash and byte 0xff"
    if what in traces:
        model, _, doc = traces[what]
        check(recorder.path_to_json(model) == doc["model"]["source"],
              f"path_to_json writes model.source as dice does: {doc['model']['source']!r}")

    # Recorder traces: written, read and written again, the same bytes; open in dice.
    sample = sample_from_trace(traces["tiny, DDIM, with a future"][2])
    rec = TraceRecorder.from_sample(sample, states_frame="world", states_kind="velocities",
                                    scale=0.6, model_name="velocities at 0.6, «MID»",
                                    model_source="a\\b")
    rng = np.random.default_rng(0)
    v = rng.normal(0.0, 1.0, (5, 12, 2))
    for s in range(4):
        rec.record_step(40 - 10 * s, v * (4 - s) / 4, x0=v, label=f"η = {40 - 10 * s}")
    rec.finish(v, scores=rng.normal(size=5), options={"k": 3, "select": "nms", "omega": 0.5})
    first = os.path.join(work, "recorded.json")
    rec.write(first)
    second = os.path.join(work, "recorded.again.json")
    recorder.write_trace(recorder.read_trace(first), second)
    check(read_bytes(first) == read_bytes(second),
          "a recorder trace read and written again is byte-identical")
    check(json.loads(read_bytes(first)) == json.loads(json.dumps(rec.to_json())),
          "to_json() is the written document (json.dumps of it reads the same)")
    code, out, err = run([dice, "render", "--trace", first, "--out",
                          os.path.join(work, "recorded.png")])
    check(code == 0, f"dice render --trace opens the recorder trace ({(out + err).strip()[-200:]})")
    schema.validate(checks, first)

    # The hand-written open traces: read, written in dice's layout, read again (same values),
    # and dice opens the rewritten file.
    examples = sorted(p for p in os.listdir(os.path.join(SOURCE, "tests", "data"))
                      if p.startswith("open_trace") and p.endswith(".json"))
    for name in examples:
        path = os.path.join(SOURCE, "tests", "data", name)
        doc = recorder.read_trace(path)
        out_path = os.path.join(work, "rewritten_" + name)
        recorder.write_trace(doc, out_path)
        with open(path) as a, open(out_path) as b:
            same = json.load(a) == json.load(b)
        code, _, err = run([dice, "render", "--trace", out_path, "--out",
                            os.path.join(work, "rewritten.png")])
        check(same and code == 0 and recorder.trace_form(doc) == "open",
              f"{name}: read, rewritten with the same values, opens in dice ({err.strip()[:200]})")
        again = os.path.join(work, "rewritten_again_" + name)
        recorder.write_trace(recorder.read_trace(out_path), again)
        check(read_bytes(out_path) == read_bytes(again), f"{name}: rewritten twice, the same bytes")
        schema.validate(checks, out_path)

    # read_trace refuses what dice's strict parser refuses, in one line naming the file.
    bad = os.path.join(work, "bad.json")
    for what, text, fragment in (
            ("a repeated key", '{"format": "dice-trace", "format": "x"}', "appears twice"),
            ("NaN", '{"format": "dice-trace", "version": 1, "x": NaN}', "NaN is not a JSON number"),
            ("nesting 100 deep", '{"format": "dice-trace", "version": 1, "x": ' + "[" * 100
             + "]" * 100 + "}", "nesting deeper than 64"),
            ("nesting 100000 deep", "[" * 100000, "nesting deeper than 64"),
            ("another format", '{"format": "dice-scene", "version": 1}', 'format: expected'),
            ("version 2", '{"format": "dice-trace", "version": 2}', "version"),
            ("not JSON", "{", "invalid JSON")):
        with open(bad, "w") as f:
            f.write(text)
        try:
            recorder.read_trace(bad)
            check(False, f"read_trace refuses {what}")
        except recorder.TraceError as e:
            check(str(e).startswith(bad) and fragment in str(e) and "\n" not in str(e),
                  f"read_trace refuses {what}: {str(e)[:160]}")
    return traces


# ---------------------------------------------------------------- the example

def check_example(checks, dice, work, schema):
    check = checks.check
    script = os.path.join(SOURCE, "python", "examples", "record_flow.py")
    with open(script) as f:
        marked = [line for line in f if line.rstrip().endswith("# record")]
    check(len(marked) == 6, f"the example marks {len(marked)} lines `# record` (docs/recording.md: "
          "5 statements on 6 lines)")
    trace = os.path.join(work, "out", "flow_trace.json")
    start = time.time()
    code, out, err = run([sys.executable, script, trace])
    check(code == 0 and os.path.exists(trace),
          f"record_flow.py writes its trace ({time.time() - start:.1f} s; {(out + err).strip()})")
    if code != 0:
        return
    doc = recorder.read_trace(trace)
    check(len(doc["steps"]) == 10 and doc["states"] == {"frame": "agent", "kind": "positions",
                                                         "scale": 0.5}
          and len(doc["samples"]["world"]) == 40 and "future" in doc["sample"],
          "the example's trace: 10 steps, agent-frame positions at scale 0.5, 40 samples, the "
          "ground truth")
    for layout in ("steps", "panel"):
        png = os.path.join(work, "out", f"flow_{layout}.png")
        code, out, err = run([dice, "render", "--trace", trace, "--layout", layout, "--out", png])
        ok = code == 0 and os.path.exists(png) and read_bytes(png)[:8] == b"\x89PNG\r\n\x1a\n"
        check(ok, f"dice render --trace out/flow_trace.json --layout {layout}: exit {code}, "
              f"a PNG ({(out + err).strip()[-160:]})")
    schema.validate(checks, trace)


# ---------------------------------------------------------------- dice_torch against dice

def check_predict_traces(checks, dice, work, schema):
    check = checks.check
    cases = [
        ("tiny, DDIM 10", TINY, 3, {"M": 20, "steps": 10, "K": 10, "omega": 2.5},
         ["--samples", "20", "--steps", "10", "--k", "10", "--omega", "2.5"]),
        ("eth, DDIM 10, η_DDIM 0.5", ETH, 5,
         {"M": 20, "steps": 10, "eta_ddim": 0.5, "K": 10, "omega": 1.5, "seed": 4},
         ["--samples", "20", "--steps", "10", "--eta-ddim", "0.5", "--k", "10", "--omega", "1.5",
          "--seed", "4"]),
        ("eth, DDPM 200, clustering", ETH, 0,
         {"M": 5, "sampler": "ddpm", "K": 3, "selector": "clustering", "cluster_radius": 0.8,
          "seed": 2},
         ["--samples", "5", "--sampler", "ddpm", "--steps", "200", "--k", "3", "--select",
          "clustering", "--radius", "0.8", "--seed", "2"]),
        ("tiny, no future, random", TINY, 100,
         {"M": 12, "steps": 20, "K": 4, "selector": "random", "select_seed": 11},
         ["--samples", "12", "--steps", "20", "--k", "4", "--select", "random",
          "--select-seed", "11"]),
    ]
    scene = data.read_scene_json(PEDESTRIANS)
    nets = {}
    for n, (what, model, index, kwargs, flags) in enumerate(cases):
        start = time.time()
        theirs = os.path.join(work, f"cpp{n}.json")
        code, _, err = run([dice, "predict", "--model", model, "--scene", PEDESTRIANS, "--index",
                            str(index), "--json", theirs] + flags)
        if code != 0:
            check(False, f"dice predict ({what}): {err.strip()}")
            continue
        net = nets.setdefault(model, load_model(model))
        c = net.config
        refs = data.enumerate_windows([scene], c.T_p, c.T_f, require_future=False)
        sample = data.build_sample([scene], refs[index], c.T_p, c.T_f, c.neighbour_radius)
        mine = os.path.join(work, f"py{n}.json")
        predict_trace(net, sample, mine, model_source=model, **kwargs)
        print(f"{what} ({os.path.basename(model)} #{index}):")
        try:
            compare_traces(recorder.read_trace(mine), recorder.read_trace(theirs))
            check(True, f"{what}: dice_torch's trace matches dice predict --json "
                  f"({time.time() - start:.1f} s)")
        except ParityError as e:
            check(False, f"{what}: dice_torch's trace vs dice predict --json: {e}")
        open_path = os.path.join(work, f"py{n}.open.json")
        _, out = predict_trace(net, sample, open_path, model_source=model, form="open", **kwargs)
        open_doc = recorder.read_trace(open_path)
        world = np.array(open_doc["samples"]["world"], np.float64)
        cpp_world = np.array(recorder.read_trace(theirs)["samples"]["world"], np.float64)
        err = float(np.abs(world - cpp_world).max() / max(1.0, np.abs(cpp_world).max()))
        check(err <= 1e-4 and len(open_doc["steps"]) == len(out["steps"]),
              f"{what}: the open form's samples.world (from y0 as agent displacements at scale "
              f"1/data_scale) within {err:.1e} of dice's")
        for path in (mine, open_path):
            code, _, err = run([dice, "render", "--trace", path, "--out",
                                os.path.join(work, "py.png")])
            check(code == 0, f"{what}: dice render --trace opens {os.path.basename(path)} "
                  f"({err.strip()[:200]})")
        schema.validate(checks, open_path)


@pytest.fixture(scope="module")
def schema():
    return Schema(SOURCE)


def test_states_to_world_match_hand_computations_for_every_frame_kind_and_scale(checks):
    check_conversions(checks)
    checks.finish()


def test_bad_recorder_inputs_are_refused_in_one_line_naming_the_argument(checks):
    check_validation(checks)
    checks.finish()


def test_heading_and_states_match_the_frames_of_dice_predict(dice, work, checks):
    check_against_cpp_frames(checks, dice, work)
    checks.finish()


def test_traces_read_and_written_again_are_byte_identical_and_open_in_dice(dice, work, schema,
                                                                            checks):
    check_round_trips(checks, dice, work, schema)
    checks.finish()


def test_record_flow_example_writes_a_trace_dice_renders(dice, work, schema, checks):
    check_example(checks, dice, work, schema)
    checks.finish()


def test_predict_trace_matches_dice_predict_json_in_both_forms(dice, work, schema, checks):
    check_predict_traces(checks, dice, work, schema)
    if schema.validator is not None:
        print(f"{schema.checked} open traces checked against docs/trace.schema.json so far")
    checks.finish()
