"""One prediction as `dice::predict` does it (core/sampling/predict.cpp): encoder → sampler → scorer →
selection → metrics, returning the fields of the trace (docs/trace.md) as numpy arrays."""

import json

import numpy as np
import torch

from . import data, metrics, recorder, select
from .diffusion import Schedule, run_sampler


@torch.no_grad()
def encode(net, model_input):
    batch = data.collate([model_input], net.config.data_scale, next(net.parameters()).device)
    return net.encoder(batch)[0].cpu().numpy()


@torch.no_grad()
def denoise(net, y, eta, context):
    """ε̂ for M samples y [M, T_f, 2] (model units) at step η with one context C [d_c]."""
    dev = next(net.parameters()).device
    y = torch.as_tensor(np.asarray(y, np.float32), device=dev)
    M = y.shape[0]
    ctx = torch.as_tensor(np.asarray(context, np.float32), device=dev)[None].expand(M, -1)
    eta_t = torch.full((M,), int(eta), dtype=torch.long, device=dev)
    return net.denoiser(y, eta_t, ctx).cpu().numpy()


@torch.no_grad()
def score(net, local, context, history=None):
    """Raw scores of M candidates local [M, T_f, 2]; history [T_p, 2] (the model input's x,
    metres) feeds the residual scorer's constant-velocity features."""
    dev = next(net.parameters()).device
    traj = torch.as_tensor(np.asarray(local, np.float32), device=dev)[None]
    ctx = torch.as_tensor(np.asarray(context, np.float32), device=dev)[None]
    hist = None if history is None else \
        torch.as_tensor(np.asarray(history, np.float32), device=dev)[None]
    return net.scorer(traj, ctx, hist)[0].cpu().numpy()


def model_units_to_local(y, scale):
    """Running sum (eq. 17) of scale·y in double, rounded to float per position."""
    return np.cumsum(scale * np.asarray(y, np.float64), axis=1).astype(np.float32)


def local_to_world(local, frame):
    return frame.to_world(np.asarray(local, np.float64)).astype(np.float32)


def softmax_probs(scores):
    s = np.asarray(scores, np.float64)
    w = np.exp(s - s.max())
    return (w / w.sum()).astype(np.float32)


def run_selection(local, scores, K, selector="nms", omega=1.0, distance="endpoint",
                  cluster_radius=1.0, select_seed=0, medoid_temperature=None):
    if selector == "nms":
        return select.select_nms(local, scores, K, omega, distance)
    if selector == "random":
        return select.select_random(len(scores), K, select_seed)
    if selector == "clustering":
        return select.select_clustering(local, K, cluster_radius)
    if selector == "kmedoids":
        weights = None if not medoid_temperature else select.medoid_weights(scores, medoid_temperature)
        return select.select_kmedoids(local, K, distance, weights)
    raise ValueError(f"unknown selector '{selector}' (valid: nms, random, clustering, kmedoids)")


def predict(net, sample, M=100, steps=10, sampler="ddim", eta_ddim=0.0, seed=0, K=20,
            selector="nms", omega=1.0, distance="endpoint", cluster_radius=1.0, select_seed=0,
            on_step=None, medoid_temperature=None):
    """on_step(step dict), when given, sees each sampler step as it is made (run_sampler)."""
    c = net.config
    frame = data.make_agent_frame(sample.history)
    model_input = data.make_model_input(sample, frame)
    context = encode(net, model_input)
    gamma = c.H // steps if sampler == "ddim" else 1
    y0, trace = run_sampler(Schedule.of(c), lambda y, eta: denoise(net, y, eta, context), M,
                            c.T_f, sampler, gamma, eta_ddim, seed, on_step=on_step)
    local = model_units_to_local(y0, c.data_scale)
    scores = score(net, local, context, model_input["x"])
    kept, decisions = run_selection(local, scores, K, selector, omega, distance, cluster_radius,
                                    select_seed, medoid_temperature)
    out = {"frame": frame, "context": context, "steps": trace, "y0": y0, "local": local,
           "world": local_to_world(local, frame), "scores": scores,
           "probs": softmax_probs(scores), "kept": kept, "decisions": decisions,
           "truth": None, "metrics": None}
    if len(sample.future) == c.T_f:
        truth_local = frame.to_local(sample.future - frame.origin).astype(np.float32)
        out["truth"] = {"local": truth_local, "world": sample.future.astype(np.float32)}
        out["metrics"] = metrics.agent_metrics(local, truth_local, kept, scores, c.lam)
    return out


def selection_defaults(net):
    """The selection `dice predict` uses without flags: the weights' recorded settings
    (net.selection_text, docs/model.md "Recorded selection"), else NMS, ω = 1 m, endpoint
    distance, r = 1 m, uniform k-medoids weights (medoid_temperature None)."""
    out = {"selector": "nms", "omega": 1.0, "distance": "endpoint", "cluster_radius": 1.0,
           "medoid_temperature": None}
    text = getattr(net, "selection_text", None)
    if text:
        recorded = json.loads(text)
        out.update({k: recorded[k] for k in out if k in recorded})
    return out


def predict_trace(net, sample, path=None, model_source="", form="dice", M=100, steps=10,
                  sampler="ddim", eta_ddim=0.0, seed=0, K=None, selector=None, omega=None,
                  distance=None, cluster_radius=None, select_seed=None, medoid_temperature=None):
    """One prediction recorded step by step as a trace, written to path when given; returns
    (recorder, predict's dict). Defaults as `dice predict`: K = min(20, M), select_seed =
    seed, the selector, ω, distance, r and the k-medoids temperature the weights recorded
    (selection_defaults; medoid_temperature 0 asks for uniform weights);
    `steps` is S for DDIM (γ = H/S) and ignored for DDPM (H steps).

    form "dice" (default): dice's full form (recorder.DiceTraceRecorder), the fields and layout
    of `dice predict --json --model MODEL_SOURCE`, so the two files compare field by field and
    `dice render --trace` treats it as its own. form "open": the open form
    (recorder.TraceRecorder), the steps' y_η and x̂0 in model units declared as agent-frame
    displacements at scale 1/data_scale, labelled "η = …", with the model's name and source."""
    c = net.config
    K = min(20, M) if K is None else K
    select_seed = seed if select_seed is None else select_seed
    defaults = selection_defaults(net)
    selector = defaults["selector"] if selector is None else selector
    omega = defaults["omega"] if omega is None else omega
    distance = defaults["distance"] if distance is None else distance
    cluster_radius = defaults["cluster_radius"] if cluster_radius is None else cluster_radius
    medoid_temperature = (defaults["medoid_temperature"] if medoid_temperature is None
                          else medoid_temperature) or None
    if sampler == "ddim":
        if steps < 1 or c.H % steps:
            raise ValueError(f"--steps: S = {steps} must divide H = {c.H}")
        S, gamma = steps, c.H // steps
    else:
        S, gamma = c.H, 1
    if form == "dice":
        rec = recorder.DiceTraceRecorder(c, model_source, sample, {
            "samples": M, "steps": S, "gamma": gamma, "sampler": sampler,
            "eta_ddim": eta_ddim, "seed": seed, "k": K, "select": selector, "omega": omega,
            "distance": distance, "cluster_radius": cluster_radius,
            "medoid_temperature": medoid_temperature, "select_seed": select_seed})
        on_step = rec.record_step
    elif form == "open":
        rec = recorder.TraceRecorder.from_sample(
            sample, states_frame="agent", states_kind="displacements", scale=1.0 / c.data_scale,
            model_name=c.name, model_source=model_source or None)

        def on_step(st):
            rec.record_step(st["eta"], st["y"], st["x0"], label=f"η = {st['eta']}")
    else:
        raise ValueError(f"predict_trace: form: expected 'dice' or 'open', got {form!r}")
    out = predict(net, sample, M, S, sampler, eta_ddim, seed, K, selector, omega, distance,
                  cluster_radius, select_seed, on_step=on_step,
                  medoid_temperature=medoid_temperature if selector == "kmedoids" else None)
    if form == "dice":
        rec.finish(out)
    else:
        options = {"k": K, "select": selector, "omega": omega, "cluster_radius": cluster_radius,
                   "distance": distance, "select_seed": select_seed}
        if medoid_temperature:
            options["medoid_temperature"] = medoid_temperature
        rec.finish(out["y0"], out["scores"], options=options)
    if path is not None:
        rec.write(path)
    return rec, out


def sample_from_trace(trace):
    """The trace's `sample` block as a data.Sample (world positions are stored as doubles)."""
    s = trace["sample"]
    nbrs = [(n["id"], np.array(n["history"], np.float64).reshape(-1, 2),
             np.array(n["valid"], np.uint8)) for n in s["neighbours"]]
    lanes = [(l["id"], np.array(l["points"], np.float64).reshape(-1, 2)) for l in s["lanes"]]
    return data.Sample(s["scene"], s["agent"], s["frame"], s["dt"],
                       np.array(s["history"], np.float64).reshape(-1, 2),
                       np.array(s["future"], np.float64).reshape(-1, 2), nbrs, lanes)
