"""Recording any sampler's reverse process as a dice trace (docs/trace.md, docs/recording.md), and
reading and writing traces with the bytes dice writes.

- `TraceRecorder`: the open form. A window in world metres, then `record_step` once per step of
  the sampling loop and `finish` with the final samples (and optionally scores and selection
  options); `write(path)` writes the trace atomically (files.write_atomic). Steps are stored as
  declared (`y`, `x0` in the recorder's frame, kind and scale, with a `states` block saying
  which), so the file keeps the sampler's own numbers and says their units; the final samples
  are converted to world metres by the rules of docs/trace.md, "States" (`states_to_world`).
- `DiceTraceRecorder`: dice's full form, for predictions of a dice model (dice_torch.predict).
- `read_trace(path)` / `write_trace(doc, path)`: any trace, read strictly (as core/io/json_strict:
  no repeated key, no nesting past 64 levels, no NaN) with every number kept as its text
  (`JsonFloat`, `JsonInt`), and written back with nlohmann's `dump(1)` layout, so a trace from
  `dice predict --json` read and written again is byte-identical.

Numbers are written as dice writes them: float32 quantities (states, samples, scores, context,
…) as the shortest decimal that reads back as the same float32, doubles (positions of the
window, dt, times, metrics) as the shortest decimal of the double, both in nlohmann's layout
(`1.5`, `2.0`, `0.0001`, `1e-05`, `1e+16`).
"""
import json
import math
import os

import numpy as np

from . import files

FORMAT = "dice-trace"
VERSION = 1
MAX_TRACE_BYTES = 2 << 30   # C++ kMaxTraceBytes
MAX_JSON_DEPTH = 64         # C++ kMaxJsonDepth
MAX_SAMPLES = 10000         # C++ kMaxSamples
MAX_T = 1000                # future and history steps of the open form
MAX_STEPS = 100000
MAX_FRAME_ID = 1000000000000
MAX_SELECT_DISTANCE = 1000.0
STATES_FRAMES = ("world", "agent")
STATES_KINDS = ("positions", "displacements", "velocities")
SELECTORS = ("nms", "random", "clustering", "kmedoids", "first")
DISTANCES = ("endpoint", "ade")
OPTION_KEYS = ("k", "select", "omega", "cluster_radius", "distance", "medoid_temperature",
               "select_seed")


class RecorderError(ValueError):
    """A recorder input of the wrong shape, type or range: one line naming the argument."""


class TraceError(ValueError):
    """A trace file that cannot be read or written: one line starting with its path."""


# ---------------------------------------------------------------- numbers as text

class JsonFloat(float):
    """A JSON number with a fraction or exponent, read from a file: a float that remembers its
    text, so writing it back gives the same characters."""
    __slots__ = ("text",)

    def __new__(cls, text):
        value = float.__new__(cls, text)
        value.text = text
        return value


class JsonInt(int):
    """A JSON integer whose text is not the canonical one (`-0`): an int that remembers it."""

    def __new__(cls, text):
        value = int.__new__(cls, text)
        value.text = text
        return value


def _parse_int(text):
    value = int(text)
    return value if str(value) == text else JsonInt(text)


def double_text(x):
    """nlohmann's text for a double: the shortest decimal that reads back as x, `D.D` in
    fixed notation for 1e-4 ≤ |x| < 1e15 (integral values end in `.0`), else `De±XX`;
    `null` when x is not finite. (nlohmann's Grisu2 writes a longer decimal of the same
    double now and then, 46.157470000000004 where the shortest is 46.15747, also for float32
    values: then the texts differ, not the values.)"""
    x = float(x)
    if not math.isfinite(x):
        return "null"
    if x == 0:
        return "-0.0" if math.copysign(1.0, x) < 0 else "0.0"
    sign = "-" if x < 0 else ""
    r = repr(abs(x))  # the shortest round-trip digits
    mantissa, _, exponent = r.partition("e")
    whole, _, fraction = mantissa.partition(".")
    digits = (whole + fraction).lstrip("0")
    e10 = int(exponent or 0) - len(fraction)
    stripped = digits.rstrip("0")
    e10 += len(digits) - len(stripped)
    digits = stripped
    k = len(digits)
    n = k + e10  # the decimal point's position after the first digit
    if k <= n <= 15:
        return sign + digits + "0" * (n - k) + ".0"
    if 0 < n <= 15:
        return sign + digits[:n] + "." + digits[n:]
    if -4 < n <= 0:
        return sign + "0." + "0" * (-n) + digits
    e = n - 1
    body = digits[0] + ("." + digits[1:] if k > 1 else "")
    return f"{sign}{body}e{'-' if e < 0 else '+'}{abs(e):02d}"


def float32_text(x):
    """The text dice writes for a float32 value: its shortest decimal (std::to_chars of the
    float) read as a double and written by nlohmann."""
    f = np.float32(x)
    if not np.isfinite(f):
        return "null"
    return double_text(float(np.format_float_scientific(f, unique=True, trim="-")))


def float32_texts(a):
    """float32_text of every value of an array, as a flat list (repeated values formatted
    once)."""
    flat = np.ascontiguousarray(np.asarray(a, np.float32).ravel())
    cache = {}
    out = []
    for bits, v in zip(flat.view(np.uint32).tolist(), flat.tolist()):  # bits: -0.0 ≠ 0.0
        t = cache.get(bits)
        if t is None:
            t = cache[bits] = float32_text(v)
        out.append(t)
    return out


# ---------------------------------------------------------------- the emitter (nlohmann dump(1))

def _string(s):
    # nlohmann escapes ", \, the named controls and other bytes below 0x20 (\u00xx, lowercase);
    # everything else, UTF-8 included, is written as it is: the same as json.dumps here.
    return json.dumps(s, ensure_ascii=False)


def _nested_texts(shape, texts, level):
    """A nested array of the given shape from its flat leaf texts."""
    if not shape:
        return texts[0]
    if shape[0] == 0:
        return "[]"
    pad, inner = " " * level, " " * (level + 1)
    step = int(np.prod(shape[1:], dtype=np.int64))
    parts = [inner + _nested_texts(shape[1:], texts[i * step:(i + 1) * step], level + 1)
             for i in range(shape[0])]
    return "[\n" + ",\n".join(parts) + "\n" + pad + "]"


def _array_text(a, level):
    a = np.asarray(a)
    if a.dtype == np.float32:
        texts = float32_texts(a)
    elif a.dtype.kind == "f":
        texts = [double_text(v) for v in a.ravel().tolist()]
    elif a.dtype.kind == "b":
        texts = ["true" if v else "false" for v in a.ravel().tolist()]
    elif a.dtype.kind in "iu":
        texts = [str(v) for v in a.ravel().tolist()]
    else:
        return _emit(a.tolist(), level)
    if a.ndim == 0:
        return texts[0]
    return _nested_texts(a.shape, texts, level)


def _emit(v, level):
    if v is None:
        return "null"
    if v is True or v is False or isinstance(v, np.bool_):
        return "true" if v else "false"
    if isinstance(v, (JsonFloat, JsonInt)):
        return v.text
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, np.float32):
        return float32_text(v)
    if isinstance(v, (float, np.floating)):
        return double_text(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, np.ndarray):
        return _array_text(v, level)
    pad, inner = " " * level, " " * (level + 1)
    if isinstance(v, dict):
        if not v:
            return "{}"
        items = []
        for key, value in v.items():
            if not isinstance(key, str):
                raise TypeError(f"trace: object key {key!r} is not a string")
            items.append(inner + _string(key) + ": " + _emit(value, level + 1))
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(v, (list, tuple)):
        if not v:
            return "[]"
        return "[\n" + ",\n".join(inner + _emit(x, level + 1) for x in v) + "\n" + pad + "]"
    raise TypeError(f"trace: cannot write a value of type {type(v).__name__}")


def dumps(doc):
    """The text of a trace document as dice writes it: nlohmann's dump(1) (one space per level,
    raw UTF-8, keys in the document's order) and a final newline."""
    return _emit(doc, 0) + "\n"


# ---------------------------------------------------------------- reading and writing any trace

def _depth_ok(root):
    stack = [(root, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, (dict, list)):
            if depth > MAX_JSON_DEPTH:
                return False
            children = value.values() if isinstance(value, dict) else value
            stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list)))
    return True


def parse_trace(text, source):
    """A trace document from JSON text; every number keeps its text (JsonFloat, JsonInt for
    non-canonical integers). Refuses what dice's strict parser refuses."""
    def pairs(items):
        out = {}
        for key, value in items:
            if key in out:
                raise TraceError(f"{source}: key {json.dumps(key, ensure_ascii=False)} appears "
                                 "twice in one object")
            out[key] = value
        return out

    def constant(name):
        raise TraceError(f"{source}: invalid JSON ({name} is not a JSON number)")

    try:
        doc = json.loads(text, parse_float=JsonFloat, parse_int=_parse_int,
                         parse_constant=constant, object_pairs_hook=pairs)
    except RecursionError:
        raise TraceError(f"{source}: nesting deeper than {MAX_JSON_DEPTH} levels") from None
    except json.JSONDecodeError as e:
        raise TraceError(f"{source}: invalid JSON at character {e.pos} ({e.msg})") from None
    if not _depth_ok(doc):
        raise TraceError(f"{source}: nesting deeper than {MAX_JSON_DEPTH} levels")
    if not isinstance(doc, dict):
        raise TraceError(f"{source}: expected a JSON object (a dice trace)")
    if doc.get("format") != FORMAT:
        raise TraceError(f'{source}: format: expected "{FORMAT}" (is this a trace from dice '
                         "predict --json?)")
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version != VERSION:
        raise TraceError(f"{source}: version: this reader reads trace version {VERSION}, the file "
                         f"has {json.dumps(version)}")
    return doc


def read_trace(path):
    """Any trace (dice's form or the open form) as a dict in file order, numbers as their
    text; `write_trace` writes it back byte for byte when it was written by dice."""
    try:
        text = files.read_text(path, MAX_TRACE_BYTES)
    except files.FileError as e:
        raise TraceError(str(e)) from None
    return parse_trace(text, path)


def write_trace(doc, path):
    """Writes a trace document (read_trace's, a recorder's to_json(), or built by hand)
    atomically with dice's layout (`dumps`)."""
    try:
        data = dumps(doc).encode("utf-8")
    except UnicodeEncodeError as e:
        raise TraceError(f"{path}: a string holds a character that is not UTF-8 ({e.reason})") \
            from None
    files.write_atomic(path, data)


def trace_form(doc):
    """"dice" for a trace with model.config (dice predict --json), "open" otherwise."""
    model = doc.get("model")
    return "dice" if isinstance(model, dict) and "config" in model else "open"


# ---------------------------------------------------------------- states → world (docs/trace.md)

def agent_frame(history):
    """dice's agent frame of a history (core/data/frames.cpp make_agent_frame): origin the
    last point, θ = atan2 of the last displacement at least 1e-3 m long, 0 if none is."""
    from .data import make_agent_frame
    return make_agent_frame(np.asarray(history, np.float64))


def states_to_world(values, history, dt, frame="world", kind="positions", scale=1.0):
    """World positions [M, T, 2] (float32) of states [M, T, 2] in the declared frame, kind and
    scale, by the rules of docs/trace.md "States" as the C++ reader applies them: per sample and
    step, divide by scale (in double, from the float32 value); velocities times dt; positions
    replace, displacements and velocities add to the running position, which starts at the last
    history point (world) or at 0 (agent); the agent frame is rotated by θ and moved to the
    last history point."""
    _choice(frame, STATES_FRAMES, "states frame")
    _choice(kind, STATES_KINDS, "states kind")
    v = np.asarray(values, np.float32).astype(np.float64) / float(scale)
    if kind == "velocities":
        v = v * float(dt)
    af = agent_frame(history)
    if kind == "positions":
        position = v
    else:
        start = np.zeros((v.shape[0], 1, 2)) if frame == "agent" else \
            np.broadcast_to(af.origin, (v.shape[0], 1, 2))
        # Sequential sums from the start point, as the C++ `position += v`.
        position = np.cumsum(np.concatenate([start, v], axis=1), axis=1)[:, 1:]
    if frame == "agent":
        position = af.to_world(position)
    return position.astype(np.float32)


# ---------------------------------------------------------------- validation

def _shape_text(shape):
    return "(" + ", ".join(str(s) for s in shape) + ")"


def _numbers(x, what):
    """x (numpy, a torch tensor of any float dtype, nested lists) as float64."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # a torch tensor (bf16 has no numpy dtype)
        x = x.detach().cpu()
        if x.is_complex():
            raise RecorderError(f"{what}: expected real numbers, got a complex tensor")
        x = x.double().numpy()
    try:
        a = np.asarray(x)
    except (ValueError, TypeError):
        raise RecorderError(f"{what}: expected an array of numbers (nested lists of one shape)") \
            from None
    if a.dtype.kind not in "fiub":
        raise RecorderError(f"{what}: expected numbers, got an array of {a.dtype}")
    return a.astype(np.float64)


def _finite32(a, what):
    """float32 values (the trace's precision), refusing NaN, ±inf and values past float32."""
    with np.errstate(over="ignore", invalid="ignore"):
        f = a.astype(np.float32)
    if not np.isfinite(f).all():
        bad = np.argwhere(~np.isfinite(f))[0]
        raise RecorderError(f"{what}: expected finite values, found {a[tuple(bad)]} at "
                            f"[{', '.join(str(int(i)) for i in bad)}]")
    return f


def _finite64(a, what):
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise RecorderError(f"{what}: expected finite values, found {a[tuple(bad)]} at "
                            f"[{', '.join(str(int(i)) for i in bad)}]")
    return a


def _points(x, what, expected=None, least=1, most=None):
    """[n, 2] float64 world metres."""
    a = _numbers(x, what)
    n_text = "n" if expected is None else str(expected)
    if a.ndim != 2 or a.shape[1] != 2 or (expected is not None and a.shape[0] != expected):
        raise RecorderError(f"{what}: expected shape [{n_text}, 2], got {_shape_text(a.shape)}")
    if a.shape[0] < least or (most is not None and a.shape[0] > most):
        raise RecorderError(f"{what}: expected [{n_text}, 2] with {least} ≤ {n_text} "
                            f"≤ {most or 'any'}, got {_shape_text(a.shape)}")
    return _finite64(a, what)


def _integer(v, what, lo=-(1 << 63), hi=(1 << 63) - 1):
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise RecorderError(f"{what}: expected an integer, got {v!r}")
    v = int(v)
    if not lo <= v <= hi:
        raise RecorderError(f"{what}: expected an integer in [{lo}, {hi}], got {v}")
    return v


def _real(v, what, lo, hi, range_text):
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                              np.floating)):
        raise RecorderError(f"{what}: expected a number {range_text}, got {v!r}")
    v = float(v)
    if not (lo <= v <= hi):
        raise RecorderError(f"{what}: expected a number {range_text}, got {v!r}")
    return v


def _choice(v, choices, what):
    if v not in choices:
        raise RecorderError(f"{what}: expected one of {', '.join(choices)}, got {v!r}")
    return v


def _text(v, what):
    if not isinstance(v, str):
        raise RecorderError(f"{what}: expected a string, got {v!r}")
    return v


def _sample_options(options, M, have_scores):
    """The selection options of an open trace, checked with dice's ranges."""
    if options is None:
        options = {}
    if not isinstance(options, dict):
        raise RecorderError(f"finish: options: expected a dict with keys among "
                            f"{', '.join(OPTION_KEYS)}, got {type(options).__name__}")
    out = {}
    for key in options:
        if key not in OPTION_KEYS:
            raise RecorderError(f"finish: options: unknown key {key!r} (known: "
                                f"{', '.join(OPTION_KEYS)})")
    if "k" in options:
        out["k"] = _integer(options["k"], "finish: options['k']", 1, M)
    if "select" in options:
        out["select"] = _choice(options["select"], SELECTORS, "finish: options['select']")
    if "omega" in options:
        out["omega"] = _real(options["omega"], "finish: options['omega']", 0.0,
                             MAX_SELECT_DISTANCE, "in [0, 1000] (metres)")
    if "cluster_radius" in options:
        r = _real(options["cluster_radius"], "finish: options['cluster_radius']", 0.0,
                  MAX_SELECT_DISTANCE, "in (0, 1000] (metres)")
        if r <= 0:
            raise RecorderError(f"finish: options['cluster_radius']: expected a number in "
                                f"(0, 1000] (metres), got {r!r}")
        out["cluster_radius"] = r
    if "distance" in options:
        out["distance"] = _choice(options["distance"], DISTANCES,
                                  "finish: options['distance']")
    if "medoid_temperature" in options:
        t = _real(options["medoid_temperature"], "finish: options['medoid_temperature']", 0.0,
                  1000.0, "in (0, 1000]")
        if t <= 0:
            raise RecorderError(f"finish: options['medoid_temperature']: expected a number in "
                                f"(0, 1000], got {t!r}")
        out["medoid_temperature"] = t
        if not have_scores:
            raise RecorderError("finish: options['medoid_temperature'] weighs k-medoids by score "
                                "and no scores were given; leave it out for uniform weights")
    if "select_seed" in options:
        out["select_seed"] = _integer(options["select_seed"], "finish: options['select_seed']",
                                      0, (1 << 64) - 1)
    selector = out.get("select", "nms" if have_scores else "clustering")
    if selector == "nms" and not have_scores:
        raise RecorderError("finish: options['select'] = 'nms' ranks by score and no scores "
                            "were given; pass scores, or select 'clustering' or 'random' "
                            "(which need none)")
    return out


# ---------------------------------------------------------------- the open form

class TraceRecorder:
    """Records one prediction of any sampler as an open-form dice trace.

    history [T_p, 2], future [T, 2] or None, neighbours [(id, history [T_p, 2], valid [T_p]
    0/1)], lanes [(id, points [n, 2])]: the window in WORLD metres. states_frame ("world" or
    "agent"), states_kind ("positions", "displacements" or "velocities") and scale (units per
    metre) declare how the arrays given to record_step and finish are written (docs/trace.md,
    "States"). model_name, model_source: free text for the figures' titles.

        rec = TraceRecorder(history, dt=0.4, future=future)
        for i, t in enumerate(times):
            y = step(y, t)
            rec.record_step(t, y, label=f"t = {t:.2f}")
        rec.finish(y, scores=scores)
        rec.write("out/trace.json")
    """

    def __init__(self, history, dt, future=None, neighbours=None, lanes=None, scene="", agent=0,
                 frame=0, states_frame="world", states_kind="positions", scale=1.0,
                 model_name=None, model_source=None):
        self.history = _points(history, "TraceRecorder: history", least=1, most=MAX_T)
        T_p = self.history.shape[0]
        self.dt = _real(dt, "TraceRecorder: dt", 1e-9, 1e9, "in [1e-9, 1e9] (seconds per step)")
        self.future = None
        if future is not None:
            future = _points(future, "TraceRecorder: future", least=0, most=MAX_T)
            self.future = future if future.shape[0] else None
        self.neighbours = None
        if neighbours is not None:
            self.neighbours = []
            for i, n in enumerate(neighbours):
                what = f"TraceRecorder: neighbours[{i}]"
                if isinstance(n, dict):
                    n = (n.get("id"), n.get("history"), n.get("valid"))
                if not isinstance(n, (tuple, list)) or len(n) != 3:
                    raise RecorderError(f"{what}: expected (id, history [T_p, 2], valid [T_p])")
                nid = _integer(n[0], what + " id")
                nh = _points(n[1], what + " history", expected=T_p)
                valid = _numbers(n[2], what + " valid")
                if valid.shape != (T_p,) or not np.isin(valid, (0, 1)).all():
                    raise RecorderError(f"{what} valid: expected shape [{T_p}] of 0/1, got "
                                        f"{_shape_text(valid.shape)}"
                                        + ("" if valid.shape != (T_p,) else " with other values"))
                self.neighbours.append((nid, nh, valid.astype(np.int64)))
        self.lanes = None
        if lanes is not None:
            self.lanes = []
            for i, lane in enumerate(lanes):
                what = f"TraceRecorder: lanes[{i}]"
                if isinstance(lane, dict):
                    lane = (lane.get("id"), lane.get("points"))
                if not isinstance(lane, (tuple, list)) or len(lane) != 2:
                    raise RecorderError(f"{what}: expected (id, points [n, 2])")
                self.lanes.append((_integer(lane[0], what + " id"),
                                   _points(lane[1], what + " points", least=2)))
        self.scene = _text(scene, "TraceRecorder: scene")
        self.agent = _integer(agent, "TraceRecorder: agent")
        self.frame = _integer(frame, "TraceRecorder: frame", -MAX_FRAME_ID, MAX_FRAME_ID)
        self.states_frame = _choice(states_frame, STATES_FRAMES, "TraceRecorder: states_frame")
        self.states_kind = _choice(states_kind, STATES_KINDS, "TraceRecorder: states_kind")
        self.scale = _real(scale, "TraceRecorder: scale", 1e-9, 1e9,
                           "in [1e-9, 1e9] (units per metre)")
        self.model_name = None if model_name is None else _text(model_name,
                                                                "TraceRecorder: model_name")
        self.model_source = None if model_source is None else \
            _text(model_source, "TraceRecorder: model_source")
        self.M = self.T = None
        self.steps = []
        self.samples = self.world = self.scores = self.options = None

    @classmethod
    def from_sample(cls, sample, **kwargs):
        """A recorder for a dice_torch.data.Sample (a window of a dice scene or ETH/UCY)."""
        return cls(sample.history, sample.dt,
                   future=sample.future if len(sample.future) else None,
                   neighbours=list(sample.neighbours), lanes=list(sample.lanes) or None,
                   scene=sample.scene_name, agent=int(sample.agent_id), frame=int(sample.frame),
                   **kwargs)

    def _states(self, x, what):
        a = _numbers(x, what)
        expected = "[M, T, 2]" if self.M is None else f"[M, T, 2] = [{self.M}, {self.T}, 2]"
        if a.ndim != 3 or a.shape[2] != 2:
            raise RecorderError(f"{what}: expected shape {expected}, got {_shape_text(a.shape)}")
        M, T = a.shape[:2]
        if not (1 <= M <= MAX_SAMPLES) or not (1 <= T <= MAX_T):
            raise RecorderError(f"{what}: expected shape [M, T, 2] with 1 ≤ M ≤ {MAX_SAMPLES} "
                                f"and 1 ≤ T ≤ {MAX_T}, got {_shape_text(a.shape)}")
        if self.M is None:
            if self.future is not None and self.future.shape[0] != T:
                raise RecorderError(f"{what}: expected T = {self.future.shape[0]} steps (the "
                                    f"future's), got shape {_shape_text(a.shape)}")
        elif (M, T) != (self.M, self.T):
            raise RecorderError(f"{what}: expected shape {expected} (as in the first array "
                                f"recorded), got {_shape_text(a.shape)}")
        values = _finite32(a, what)
        self.M, self.T = M, T  # fixed by the first array accepted
        return values

    def record_step(self, time, y, x0=None, label=None):
        """One step of the sampler: y (the state entering or leaving the step, whichever the
        loop has; record them consistently) and optionally x0 (the step's estimate of the clean
        sample), both [M, T, 2] in the declared states; time any finite number (η, t ∈ [0, 1])
        or None; label the text the figures show for this step (e.g. "t = 0.25")."""
        if self.samples is not None:
            raise RecorderError("record_step: called after finish; record every step first")
        if len(self.steps) >= MAX_STEPS:
            raise RecorderError(f"record_step: at most {MAX_STEPS} steps fit in a trace")
        step = {}
        if time is not None:
            if hasattr(time, "item") and not isinstance(time, (int, float)):
                time = time.item()  # a 0-d tensor or numpy scalar
            if isinstance(time, bool) or not isinstance(time, (int, float)) or \
                    not math.isfinite(time):
                raise RecorderError(f"record_step: time: expected a finite number or None, got "
                                    f"{time!r}")
            step["time"] = time
        if label is not None:
            step["label"] = _text(label, "record_step: label")
        step["y"] = self._states(y, "record_step: y")
        if x0 is not None:
            step["x0"] = self._states(x0, "record_step: x0")
        self.steps.append(step)

    def finish(self, samples, scores=None, options=None):
        """The final samples [M, T, 2] in the declared states (converted to world metres here),
        scores [M] (higher = better) or None, and the selection options to show (keys among k,
        select, omega, cluster_radius, distance, select_seed; docs/trace.md)."""
        if self.samples is not None:
            raise RecorderError("finish: called twice")
        values = self._states(samples, "finish: samples")
        if scores is not None:
            s = _numbers(scores, "finish: scores")
            if s.shape != (self.M,):
                raise RecorderError(f"finish: scores: expected shape [M] = [{self.M}], got "
                                    f"{_shape_text(s.shape)}")
            scores = _finite32(s, "finish: scores")
        self.options = _sample_options(options, self.M, scores is not None)
        self.samples = values
        self.scores = scores
        self.world = states_to_world(values, self.history, self.dt, self.states_frame,
                                     self.states_kind, self.scale)
        return self.world

    def to_json(self):
        """The trace as a dict in dice's key order (alphabetical, as nlohmann writes objects),
        float32 quantities as JsonFloat (their text is the shortest float32 decimal)."""
        if self.samples is None:
            raise RecorderError("to_json: call finish(samples) first")

        doc = {"format": FORMAT}
        model = {}
        if self.model_name is not None:
            model["name"] = self.model_name
        if self.model_source is not None:
            model["source"] = self.model_source
        if model:
            doc["model"] = model
        if self.options:
            doc["options"] = {k: self.options[k] for k in sorted(self.options)}
        sample = {"agent": self.agent, "dt": self.dt, "frame": self.frame}
        if self.future is not None:
            sample["future"] = self.future.tolist()
        sample["history"] = self.history.tolist()
        if self.lanes is not None:
            sample["lanes"] = [{"id": i, "points": p.tolist()} for i, p in self.lanes]
        if self.neighbours is not None:
            sample["neighbours"] = [{"history": h.tolist(), "id": i, "valid": v.tolist()}
                                    for i, h, v in self.neighbours]
        sample["scene"] = self.scene
        doc["sample"] = sample
        doc["samples"] = {"world": _f32(self.world)}
        if self.scores is not None:
            doc["scores"] = _f32(self.scores)
        if self.steps:
            doc["states"] = {"frame": self.states_frame, "kind": self.states_kind,
                             "scale": self.scale}
            doc["steps"] = [{k: (_f32(v) if k in ("y", "x0") else v)
                             for k, v in sorted(st.items())} for st in self.steps]
        doc["version"] = VERSION
        return doc

    def write(self, path):
        """Writes the trace atomically (files.write_atomic: temporary file, fsync, rename;
        /dev/stdout and devices written through)."""
        write_trace(self.to_json(), path)


def _f32(a):
    """Nested lists of JsonFloat holding the float32 texts of an array's values."""
    a = np.asarray(a, np.float32)
    return _rebuild(a.shape, [JsonFloat(t) for t in float32_texts(a)])


def _rebuild(shape, leaves):
    """Nested lists of the given shape from flat leaves."""
    if len(shape) <= 1:
        return list(leaves)
    step = int(np.prod(shape[1:]))
    return [_rebuild(shape[1:], leaves[i * step:(i + 1) * step]) for i in range(shape[0])]


# ---------------------------------------------------------------- dice's own form

def path_to_json(path):
    """A path as dice writes it into JSON (core/base/common.cpp path_to_json): a backslash
    doubled, a byte that is not valid UTF-8 as \\xNN, everything else as it is."""
    raw = os.fsencode(path).replace(b"\\", b"\\\\")
    return raw.decode("utf-8", errors="backslashreplace")


def _config_object(config_text):
    """model.config as dice writes it: the config JSON parsed and written with sorted keys."""
    def ordered(v):
        if isinstance(v, dict):
            return {k: ordered(v[k]) for k in sorted(v)}
        if isinstance(v, list):
            return [ordered(x) for x in v]
        return v
    return ordered(json.loads(config_text))


class DiceTraceRecorder:
    """dice's full trace form (docs/trace.md, the table) for a prediction of a dice model, the
    fields in the order and with the numbers `dice predict --json` writes: record_step per
    sampler call (the dicts of diffusion.run_sampler's on_step), then finish with the rest of
    the prediction (the dict of dice_torch.predict.predict)."""

    def __init__(self, config, model_source, sample, options):
        self.config = config
        self.model_source = model_source
        self.sample = sample
        self.options = options
        self.steps = []
        self.result = None

    def record_step(self, step):
        """step: {eta, eta_next, alpha_bar, alpha_bar_next, y, eps, x0} in model units."""
        if self.result is not None:
            raise RecorderError("record_step: called after finish")
        M, T = self.options["samples"], self.config.T_f
        for key in ("y", "eps", "x0"):
            a = np.asarray(step[key])
            if a.shape != (M, T, 2):
                raise RecorderError(f"record_step: {key}: expected shape [M, T, 2] = [{M}, {T}, "
                                    f"2], got {_shape_text(a.shape)}")
        self.steps.append({"alpha_bar": float(step["alpha_bar"]),
                           "alpha_bar_next": float(step["alpha_bar_next"]),
                           "eps": _f32(step["eps"]), "eta": int(step["eta"]),
                           "eta_next": int(step["eta_next"]), "index": len(self.steps),
                           "x0": _f32(step["x0"]), "y": _f32(step["y"])})

    def finish(self, result):
        """result: {frame, context, y0, local, world, scores, probs, kept, decisions, truth,
        metrics} (dice_torch.predict.predict's dict)."""
        if self.result is not None:
            raise RecorderError("finish: called twice")
        self.result = result

    def to_json(self):
        if self.result is None:
            raise RecorderError("to_json: call finish(result) first")
        r, s, o = self.result, self.sample, self.options
        option_keys = ["cluster_radius", "distance", "eta_ddim", "k", "omega", "samples",
                       "sampler", "seed", "select", "select_seed", "steps", "gamma"]
        if "precision" in o:
            option_keys.append("precision")
        # Written only for weighted k-medoids, as dice writes it.
        if o.get("medoid_temperature"):
            option_keys.append("medoid_temperature")
        options = {k: o[k] for k in sorted(option_keys)}
        for k in ("cluster_radius", "eta_ddim", "omega", "medoid_temperature"):
            if k in options:
                options[k] = float(options[k])
        frame = r["frame"]
        doc = {
            "context": _f32(r["context"]),
            "format": FORMAT,
            "frame": {"origin": [float(frame.origin[0]), float(frame.origin[1])],
                      "theta": float(frame.theta)},
        }
        if r["metrics"] is not None:
            m = r["metrics"]
            doc["metrics"] = {
                "min_ade": float(m["min_ade"]), "min_fde": float(m["min_fde"]),
                "miss": bool(m["miss"]), "miss_max": bool(m["miss_max"]),
                "oracle_ade": float(m["oracle_ade"]), "oracle_fde": float(m["oracle_fde"]),
                "oracle_index": int(m["oracle_index"]),
                "per_candidate": [{"ade": float(p["ade"]), "fde": float(p["fde"]),
                                   "psi": float(p["psi"])} for p in m["per_candidate"]],
                "rank_corr": None if math.isnan(m["rank_corr"]) else float(m["rank_corr"]),
                "regret": float(m["regret"])}
        else:
            doc["metrics"] = None
        doc["model"] = {"config": _config_object(self.config.to_json_text()),
                        "source": path_to_json(self.model_source)}
        doc["options"] = options
        doc["probs"] = _f32(r["probs"])
        doc["sample"] = {
            "agent": int(s.agent_id), "dt": float(s.dt), "frame": int(s.frame),
            "future": np.asarray(s.future, np.float64).reshape(-1, 2).tolist(),
            "history": np.asarray(s.history, np.float64).tolist(),
            "lanes": [{"id": int(i), "points": np.asarray(p, np.float64).tolist()}
                      for i, p in s.lanes],
            "neighbours": [{"history": np.asarray(h, np.float64).tolist(), "id": int(i),
                            "valid": [int(v) for v in valid]} for i, h, valid in s.neighbours],
            "scene": s.scene_name}
        doc["samples"] = {"local": _f32(r["local"]), "world": _f32(r["world"]),
                          "y0": _f32(r["y0"])}
        doc["scores"] = _f32(r["scores"])
        doc["selection"] = {
            "decisions": [{"candidate": int(d["candidate"]), "distance": float(d["distance"]),
                           "filled": bool(d["filled"]), "kept": bool(d["kept"]),
                           "kept_order": int(d["kept_order"]), "rank": int(d["rank"]),
                           "suppressed_by": int(d["suppressed_by"])} for d in r["decisions"]],
            "kept": [int(k) for k in r["kept"]]}
        doc["steps"] = self.steps
        doc["truth"] = None if r["truth"] is None else {
            "local": _f32(r["truth"]["local"]),
            "world": _f32(r["truth"]["world"])}
        doc["version"] = VERSION
        return doc

    def write(self, path):
        write_trace(self.to_json(), path)
