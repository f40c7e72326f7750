"""Compare the PyTorch modules with a `dice predict --json` trace written by the C++ build.

Checks, for one trace: the data side (scene file → windows → the trace's sample, frame θ), the
context C, ε̂ at every step given the trace's y_η (teacher-forced, so one step's error does not
feed the next), the sampler's update (y_η' from the trace's y_η and ε̂), a free-running Python
sampler against the trace's final samples, the scores on the trace's candidates, the selection
decisions and the metrics. Returns {quantity: max error} and raises on a mismatch.
"""
import math

import numpy as np

from . import data, metrics
from .diffusion import Schedule, run_sampler, sampler_update
from . import predict as P


class ParityError(AssertionError):
    pass


def _rel(a, b):
    """max |a − b| / max(1, max |b|) for float32 quantities: relative to the quantity's
    scale, absolute near 0."""
    # Trace floats are the shortest decimals of float32 values: read them back as float32.
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float32).astype(np.float64)
    if a.shape != b.shape:
        raise ParityError(f"shape {a.shape} vs {b.shape}")
    if a.size == 0:
        return 0.0
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def check_trace(net, trace, scene_path=None, index=None, tol=None, log=print, scenes=None):
    """scene_path (a scene JSON, windows without a required future) or scenes (an ETH/UCY split,
    full windows only, as `dice predict --data`) with the window index: also check that Python's
    reader and windows build the trace's sample."""
    tol = tol or {}
    c = net.config
    errors = {}

    def record(name, err, bound):
        errors[name] = err
        log(f"  {name:<22} max error {err:.3e} (bound {bound:.0e})")
        if not err <= bound:
            raise ParityError(f"{name}: max error {err:.3e} exceeds {bound:.0e}")

    sample = P.sample_from_trace(trace)
    if scene_path is not None or scenes is not None:
        # The data side: the scene file read in Python gives the sample the C++ picked.
        if scene_path is not None:
            scenes = [data.read_scene_json(scene_path)]
        refs = data.enumerate_windows(scenes, c.T_p, c.T_f, require_future=scene_path is None)
        mine = data.build_sample(scenes, refs[index or 0], c.T_p, c.T_f, c.neighbour_radius)
        same = (mine.agent_id == sample.agent_id and mine.frame == sample.frame
                and np.array_equal(mine.history, sample.history)
                and np.array_equal(mine.future, sample.future)
                and [n[0] for n in mine.neighbours] == [n[0] for n in sample.neighbours]
                and all(np.array_equal(a[2], b[2]) and np.array_equal(a[1], b[1])
                        for a, b in zip(mine.neighbours, sample.neighbours))
                and len(mine.lanes) == len(sample.lanes))
        if not same:
            raise ParityError(f"{scene_path or 'split'}: window {index} read in Python differs "
                              "from the trace's sample")
        log(f"  sample                 identical (agent {sample.agent_id}, frame {sample.frame}, "
            f"{len(sample.neighbours)} neighbours, {len(sample.lanes)} lanes)")
    frame = data.make_agent_frame(sample.history)
    record("frame.theta", abs(frame.theta - trace["frame"]["theta"]), 1e-12)

    model_input = data.make_model_input(sample, frame)
    if c.use_map:
        log(f"  lane segments          {model_input['lane_vec'].shape[0]}")
    context = P.encode(net, model_input)
    record("context", _rel(context, trace["context"]), tol.get("context", 2e-5))

    opts = trace["options"]
    ctx = np.array(trace["context"], np.float32)  # the C++ C, so the denoiser is checked alone
    worst_eps = worst_update = 0.0
    schedule = Schedule.of(c)
    steps = trace["steps"]
    for s, st in enumerate(steps):
        y = np.array(st["y"], np.float32)
        eps = P.denoise(net, y, st["eta"], ctx)
        worst_eps = max(worst_eps, _rel(eps, st["eps"]))
        # One sampler update from the trace's y_η and ε̂ (step noise drawn here, as in C++).
        y_next, x0 = sampler_update(schedule, y, np.array(st["eps"], np.float32), st["eta"],
                                    st["eta_next"], opts["sampler"], opts["eta_ddim"],
                                    opts["seed"])
        expected = steps[s + 1]["y"] if s + 1 < len(steps) else trace["samples"]["y0"]
        worst_update = max(worst_update, _rel(x0, st["x0"]), _rel(y_next, expected))
    record(f"eps ({len(steps)} steps)", worst_eps, tol.get("eps", 5e-5))
    record("sampler update, x0", worst_update, tol.get("update", 1e-6))

    # The whole Python pipeline from the sample (encoder, free-running sampler, scorer,
    # selection): errors compound here, so it is compared last and more loosely.
    full = P.predict(net, sample, opts["samples"], opts["steps"], opts["sampler"],
                     opts["eta_ddim"], opts["seed"], opts["k"], opts["select"], opts["omega"],
                     opts["distance"], opts["cluster_radius"], opts["select_seed"])
    record("samples.y0 (free run)", _rel(full["y0"], trace["samples"]["y0"]), tol.get("y0", 1e-4))
    record("scores (free run)", _rel(full["scores"], trace["scores"]), tol.get("y0", 1e-4))
    # Not a check: float-level score differences may reorder near-tied candidates here (the
    # selection itself is checked exactly below, on the trace's own scores).
    same = full["kept"] == trace["selection"]["kept"]
    log(f"  kept (free run)        {'identical' if same else 'reordered by near-ties: '}"
        f"{'' if same else str(full['kept']) + ' vs ' + str(trace['selection']['kept'])}")
    record("initial noise y_H", _rel(
        run_sampler(schedule, lambda y, eta: np.zeros_like(y), opts["samples"], c.T_f, "ddim",
                    c.H, 0.0, opts["seed"], record_trace=True)[1][0]["y"], steps[0]["y"]), 0.0)

    local_c = np.array(trace["samples"]["local"], np.float32)
    local = P.model_units_to_local(np.array(trace["samples"]["y0"], np.float32), c.data_scale)
    record("samples.local", _rel(local, local_c), 1e-6)
    record("samples.world", _rel(P.local_to_world(local_c, frame), trace["samples"]["world"]), 1e-6)
    scores = P.score(net, local_c, ctx, model_input["x"])
    record("scores", _rel(scores, trace["scores"]), tol.get("scores", 5e-5))

    # Selection and metrics from the C++ scores, so a near-tie cannot flip an order.
    scores_c = np.array(trace["scores"], np.float32)
    kept, decisions = P.run_selection(local_c, scores_c, opts["k"], opts["select"], opts["omega"],
                                      opts["distance"], opts["cluster_radius"],
                                      opts["select_seed"], opts.get("medoid_temperature"))
    if kept != trace["selection"]["kept"]:
        raise ParityError(f"selection.kept {kept} vs {trace['selection']['kept']}")
    worst_dist = 0.0
    for mine, theirs in zip(decisions, trace["selection"]["decisions"]):
        for key in ("candidate", "rank", "kept", "filled", "kept_order", "suppressed_by"):
            if mine[key] != theirs[key]:
                raise ParityError(f"selection.decisions[{mine['candidate']}].{key}: {mine[key]} "
                                  f"vs {theirs[key]}")
        worst_dist = max(worst_dist, abs(mine["distance"] - theirs["distance"]))
    log(f"  selection              identical ({len(kept)} kept, "
        f"{sum(d['filled'] for d in decisions)} filled, "
        f"{sum(d['suppressed_by'] >= 0 for d in decisions)} suppressed)")
    record("decision distances", worst_dist, 1e-9)

    if trace["truth"] is not None:
        truth_local = frame.to_local(sample.future - frame.origin).astype(np.float32)
        record("truth.local", _rel(truth_local, trace["truth"]["local"]), 1e-6)
        record("truth.world", _rel(sample.future.astype(np.float32), trace["truth"]["world"]), 0.0)
        m = metrics.agent_metrics(local_c, np.array(trace["truth"]["local"], np.float32), kept,
                                  scores_c, c.lam)
        tm = trace["metrics"]
        worst = 0.0
        for key in ("min_ade", "min_fde", "oracle_ade", "oracle_fde", "regret"):
            worst = max(worst, abs(m[key] - tm[key]))
        for key in ("miss", "miss_max", "oracle_index"):
            if m[key] != tm[key]:
                raise ParityError(f"metrics.{key}: {m[key]} vs {tm[key]}")
        rc = tm["rank_corr"]
        if (rc is None) != math.isnan(m["rank_corr"]):
            raise ParityError(f"metrics.rank_corr: {m['rank_corr']} vs {rc}")
        if rc is not None:
            worst = max(worst, abs(m["rank_corr"] - rc))
        for mine, theirs in zip(m["per_candidate"], tm["per_candidate"]):
            for key in ("ade", "fde", "psi"):
                worst = max(worst, abs(mine[key] - theirs[key]))
        record("metrics", worst, 1e-9)
    return errors




# Free-running comparisons of two traces of one prediction (Python's and the C++'s): float
# errors compound along the sampler, so these are the bounds of check_trace's free run.
TRACE_TOLERANCES = {
    "context": 2e-5, "frame": 1e-12,
    "steps.alpha_bar": 1e-12, "steps.alpha_bar_next": 1e-12,  # the schedule's products
    "steps.y": 1e-4, "steps.eps": 1e-4, "steps.x0": 1e-4,
    "samples.y0": 1e-4, "samples.local": 1e-4, "samples.world": 1e-4,
    "scores": 1e-4, "probs": 1e-4,
    "truth.local": 1e-6, "truth.world": 0.0,
    "metrics": 1e-4, "selection.decisions.distance": 1e-4,
}


def compare_traces(mine, theirs, tol=None, log=print):
    """Two trace documents of the same prediction (e.g. dice_torch.predict.predict_trace's and
    `dice predict --json`'s, both read with recorder.read_trace or json.load): the same fields
    in the same order, the same array lengths, equal strings, booleans and selection
    integers, and every number within its field's bound of TRACE_TOLERANCES (relative to
    max(1, |value|) over the field; fields not listed must be equal). Returns {field: max
    error}; raises ParityError naming the first field that differs."""
    bounds = dict(TRACE_TOLERANCES, **(tol or {}))
    groups = {}

    def bound_of(field):
        while field:
            if field in bounds:
                return field, bounds[field]
            field = field.rpartition(".")[0]
        return "", 0.0

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    def walk(a, b, field, where):
        if isinstance(b, dict):
            if not isinstance(a, dict) or list(a) != list(b):
                mine_keys = list(a) if isinstance(a, dict) else type(a).__name__
                raise ParityError(f"{where or 'the trace'}: fields {mine_keys} vs {list(b)}")
            for k in b:
                walk(a[k], b[k], f"{field}.{k}" if field else k, f"{where}.{k}" if where else k)
        elif isinstance(b, list):
            if not isinstance(a, list) or len(a) != len(b):
                raise ParityError(f"{where}: {len(a) if isinstance(a, list) else type(a).__name__}"
                                  f" entries vs {len(b)}")
            for i, (x, y) in enumerate(zip(a, b)):
                walk(x, y, field, f"{where}[{i}]")
        elif number(a) and number(b):
            name, bound = bound_of(field)
            if bound == 0.0 and not float(a) == float(b):
                raise ParityError(f"{where}: {a} vs {b}")
            if bound:
                groups.setdefault(name, ([], []))
                groups[name][0].append(float(a))
                groups[name][1].append(float(b))
        elif a != b or type(a) is not type(b):
            raise ParityError(f"{where}: {a!r} vs {b!r}")

    walk(mine, theirs, "", "")
    errors = {}
    for name, (a, b) in groups.items():
        b = np.asarray(b, np.float64)
        err = float(np.max(np.abs(np.asarray(a) - b)) / max(1.0, float(np.max(np.abs(b)))))
        errors[name] = err
        log(f"  {name:<30} max error {err:.3e} (bound {bounds[name]:.0e})")
        if not err <= bounds[name]:
            raise ParityError(f"{name}: max error {err:.3e} exceeds {bounds[name]:.0e}")
    return errors
