#!/usr/bin/env python3
"""A small predictor dice did not make: conditional flow matching with an MLP.

It is here so that a model with another network, another sampler and no score head goes
through dice end to end (docs/predictions.md): trained on one ETH/UCY fold in a few CPU minutes,
its weights bundled (assets/models/flow_mlp_eth.safetensors, about 0.5 MB), sampled into a
prediction set of the fold's test split, then measured by `dice eval --predictions` beside DICE
on the same windows and browsed in dice-view.

    python python/examples/flow_mlp.py train --data DIR --fold eth \
        --out assets/models/flow_mlp_eth.safetensors
    python python/examples/flow_mlp.py sample --data DIR --fold eth --split test \
        --weights assets/models/flow_mlp_eth.safetensors --out out/flow_eth_test.safetensors

The model: the history as 7 displacements in the agent frame (x along the last step, dice's
heading rule) → a context of 64; a velocity field v(x_t, t, context) over the 12 future
positions (agent frame, divided by the training futures' RMS) carries Gaussian noise at t = 0
to the future at t = 1 (rectified-flow targets x1 − x0), sampled with Euler steps. The windows,
frames and world coordinates are dice_torch.data's, which are dice's (python/tests/test_data_eth.py).
Training checkpoints atomically every epoch (OUT.ckpt) and `--resume` continues from it.
"""
import argparse
import io
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn

from dice_torch import data, files, safetensors_io
from dice_torch.predictions import PredictionSetWriter

T_P, T_F, DT = 8, 12, 0.4
NAME = "flow-mlp"


class FlowMLP(nn.Module):
    def __init__(self, width=256, context=64):
        super().__init__()
        self.encode = nn.Sequential(nn.Linear(2 * (T_P - 1), 128), nn.SiLU(), nn.Linear(128, context))
        self.velocity = nn.Sequential(
            nn.Linear(2 * T_F + 16 + context, width), nn.SiLU(),
            nn.Linear(width, width), nn.SiLU(),
            nn.Linear(width, width), nn.SiLU(),
            nn.Linear(width, 2 * T_F))

    def forward(self, x_t, t, history):
        """x_t [B, 2 T_f], t [B], history [B, 2 (T_p − 1)] (normalised) → v [B, 2 T_f]."""
        freqs = torch.arange(8, dtype=x_t.dtype, device=x_t.device)
        angles = t[:, None] * (2.0 ** freqs)[None, :] * math.pi
        time = torch.cat([torch.sin(angles), torch.cos(angles)], dim=1)
        return self.velocity(torch.cat([x_t, time, self.encode(history)], dim=1))


def windows_of(data_dir, fold, split, with_samples=False):
    """(history displacements [N, 7, 2] agent frame, futures [N, 12, 2] agent frame, samples of
    dice_torch.data or None, frames): every window with a full history and future."""
    scenes = data.load_split(data_dir, fold, split)
    refs = data.enumerate_windows(scenes, T_P, T_F)
    hist, fut, samples, frames = [], [], [], []
    for ref in refs:
        if with_samples:
            s = data.build_sample(scenes, ref, T_P, T_F)
            h, f = s.history, s.future
            samples.append(s)
        else:
            pts = scenes[ref.scene].agents[ref.agent].points
            h = np.array([[p[1], p[2]] for p in pts[ref.current - T_P + 1:ref.current + 1]])
            f = np.array([[p[1], p[2]] for p in pts[ref.current + 1:ref.current + 1 + T_F]])
        frame = data.make_agent_frame(h)
        hist.append(frame.to_local(h[1:] - h[:-1]))
        fut.append(frame.to_local(f - h[-1]))
        frames.append(frame)
    return (np.array(hist, np.float32), np.array(fut, np.float32), samples if with_samples else None,
            frames)


def save_weights(net, scale, path, info):
    tensors = {k: v.detach().cpu().numpy() for k, v in net.state_dict().items()}
    meta = {"format": "flow-mlp-v1", "scale": repr(float(scale)), "info": json.dumps(info)}
    safetensors_io.write(path, tensors, meta)


def load_weights(path):
    tensors, meta = safetensors_io.read(path)
    if meta.get("format") != "flow-mlp-v1":
        sys.exit(f"flow_mlp.py: {path}: not flow-mlp weights (metadata format "
                 f"{meta.get('format')!r}); train them with `flow_mlp.py train`")
    net = FlowMLP()
    net.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in tensors.items()})
    return net, float(meta["scale"])


def train(args):
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    hist, fut, _, _ = windows_of(args.data, args.fold, "train")
    scale = float(np.sqrt(np.mean(fut.astype(np.float64) ** 2)))
    h = torch.from_numpy(hist.reshape(len(hist), -1) / scale)
    y = torch.from_numpy(fut.reshape(len(fut), -1) / scale)
    net = FlowMLP()
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    ckpt = args.out + ".ckpt"
    epoch0 = 0
    if args.resume and os.path.exists(ckpt):
        state = torch.load(ckpt, weights_only=True)
        net.load_state_dict(state["net"])
        # The moments and step counts; the groups (rates as floats, which torch 1.13's
        # weights-only reader refuses) are this run's own, set again each step below.
        opt.load_state_dict({"state": state["moments"],
                             "param_groups": opt.state_dict()["param_groups"]})
        epoch0 = int(state["epoch"])
        torch.set_rng_state(state["rng"])
        print(f"resumed from {ckpt} after epoch {epoch0}")
    steps_per_epoch = math.ceil(len(h) / args.batch)
    total = steps_per_epoch * args.epochs
    started = time.time()
    for epoch in range(epoch0, args.epochs):
        order = torch.randperm(len(h))
        loss_sum = 0.0
        for b in range(steps_per_epoch):
            step = epoch * steps_per_epoch + b
            for group in opt.param_groups:  # cosine to 1 % of the rate
                group["lr"] = args.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * step / total)))
            idx = order[b * args.batch:(b + 1) * args.batch]
            x1, cond = y[idx], h[idx]
            # Speed augmentation, as ETH needs (docs/results.md, "ETH"): past and future scaled alike.
            factor = torch.exp(torch.empty(len(idx), 1).uniform_(math.log(0.5), math.log(2.0)))
            x1, cond = x1 * factor, cond * factor
            x0 = torch.randn_like(x1)
            t = torch.rand(len(idx))
            x_t = (1 - t[:, None]) * x0 + t[:, None] * x1
            loss = ((net(x_t, t, cond) - (x1 - x0)) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += loss.item()
        print(f"epoch {epoch + 1}/{args.epochs}: loss {loss_sum / steps_per_epoch:.4f} "
              f"({time.time() - started:.0f} s)", flush=True)
        buf = io.BytesIO()
        torch.save({"net": net.state_dict(), "moments": opt.state_dict()["state"], "epoch": epoch + 1,
                    "rng": torch.get_rng_state()}, buf)
        files.write_atomic(ckpt, buf.getvalue())
    save_weights(net, scale, args.out, {"fold": args.fold, "epochs": args.epochs, "seed": args.seed,
                                        "windows": len(h), "batch": args.batch, "lr": args.lr})
    print(f"wrote {args.out} ({len(h)} training windows, scale {scale:.4f} m)")


@torch.no_grad()
def sample(args):
    torch.set_num_threads(args.threads)
    net, scale = load_weights(args.weights)
    net.eval()
    hist, _, samples, frames = windows_of(args.data, args.fold, args.split, with_samples=True)
    if args.limit:
        samples, frames = samples[:args.limit], frames[:args.limit]
    gen = torch.Generator().manual_seed(args.seed)
    M, S = args.samples, args.steps
    with PredictionSetWriter(args.out, samples=M, history_steps=T_P, future_steps=T_F, dt=DT,
                             model=NAME, source=args.weights,
                             steps=S if args.with_steps else None, states_frame="agent",
                             states_scale=1.0 / scale,
                             step_labels=[f"t = {k / S:.1f}" for k in range(S)]
                             if args.with_steps else None) as out:
        for n, (s, frame) in enumerate(zip(samples, frames)):
            cond = torch.from_numpy(hist[n].reshape(1, -1) / scale).repeat(M, 1)
            x = torch.randn(M, 2 * T_F, generator=gen)
            states = []
            for k in range(S):
                states.append(x.reshape(M, T_F, 2).numpy().copy())
                t = torch.full((M,), k / S)
                x = x + net(x, t, cond) / S
            local = x.reshape(M, T_F, 2).numpy().astype(np.float64) * scale
            world = frame.to_world(local)
            out.add(s.history, world, s.scene_name, s.agent_id, s.frame, future=s.future,
                    states=np.array(states) if args.with_steps else None,
                    neighbours=s.neighbours)
    print(f"wrote {args.out}: {len(samples)} windows of {args.fold} {args.split}, M = {M}, "
          f"{S} Euler steps")


def main(argv):
    parser = argparse.ArgumentParser(prog="flow_mlp.py", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train on a fold's training split")
    s = sub.add_parser("sample", help="sample a split into a prediction set")
    for p in (t, s):
        p.add_argument("--data", default=os.environ.get("DICE_DATA", ""))
        p.add_argument("--fold", default="eth")
        p.add_argument("--threads", type=int, default=2)
        p.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", required=True)
    t.add_argument("--epochs", type=int, default=12)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--resume", action="store_true")
    s.add_argument("--split", default="test")
    s.add_argument("--weights", required=True)
    s.add_argument("--samples", type=int, default=100)
    s.add_argument("--steps", type=int, default=10)
    s.add_argument("--with-steps", action="store_true", help="record the Euler states")
    s.add_argument("--limit", type=int, default=0, help="only the first N windows (0 = all)")
    s.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    if not args.data:
        sys.exit("flow_mlp.py: --data: no ETH/UCY directory given and DICE_DATA is not set")
    train(args) if args.command == "train" else sample(args)


if __name__ == "__main__":
    main(sys.argv[1:])
