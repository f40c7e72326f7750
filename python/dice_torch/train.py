"""Train DICE with PyTorch's DistributedDataParallel; writes a weights file `dice` loads.

    torchrun --nproc_per_node N -m dice_torch.train --data DIR --fold F \
        --stage denoiser|scorer --out FILE [--config tiny|paper|JSON] [--init FILE] \
        [--epochs E] [--resume] ...
    (one process: python3 -m dice_torch.train ..., or the console script dice-torch-train)

The same data windows, preprocessing, loss and schedule as `dice train` (core/train/train.cpp,
docs/training.md). A global batch of --batch agents is split over the processes; η and ε of
every agent are drawn from (seed, global step), so the draws do not depend on the process count.
gloo on CPU, nccl on GPUs. Checkpoint OUT.torch.ckpt (atomic), log OUT.log.jsonl.
"""
import argparse
import datetime
import io
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel as DDP

from . import data, files, metrics, safetensors_io
from ._cli import program_name, usage_name
from .config import ModelConfig
from .diffusion import GOLDEN, MASK64, Rng, Schedule, _splitmix64_np, hash_key, normal_fill
from .init import decays, init_like_dice
from .model import DiceNet
from .weights import (WeightsError, check_torch_tensors, load_model, param_shapes, save_model,
                      torch_load_bytes)

# v2: everything but the tensors is JSON text, so torch.load(weights_only=True) reads it (torch
# 1.13's restricted unpickler has no floats). v1 pickled the options and AdamW's groups directly.
CHECKPOINT_FORMAT = "dice-torch-checkpoint-v2"
OLD_CHECKPOINT_FORMATS = ("dice-torch-checkpoint-v1",)
STATE_FIELDS = ("epoch", "step_in_epoch", "global_step", "elapsed", "last_val", "data_rng")
MASK63 = (1 << 63) - 1
DATA_SALT, VAL_SALT = 0xDA7A, 0x7A1  # the C++ trainer's salts (core/train/train.cpp)


class TrainError(RuntimeError):
    pass


def parse_args(argv):
    p = argparse.ArgumentParser(prog=usage_name("dice_torch.train"),
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=os.environ.get("DICE_DATA", ""),
                   help="ETH/UCY directory (default: $DICE_DATA)")
    p.add_argument("--fold", help="eth | hotel | univ | zara1 | zara2")
    p.add_argument("--scene", help="train on a dice scene JSON instead (tests, synthetic data)")
    p.add_argument("--stage", required=True, choices=["denoiser", "scorer"])
    p.add_argument("--out", required=True, help="weights to write")
    p.add_argument("--resume", action="store_true", help="continue from OUT.torch.ckpt")
    p.add_argument("--config", default="paper", help="stage 1: tiny | paper | JSON config file")
    p.add_argument("--init", default="",
                   help="a dice weights file: stage 1 continues it (its config, data_scale and "
                        "weights), stage 2 scores its frozen samples")
    p.add_argument("--epochs", type=int, default=0, help="default 80 (denoiser) / 20 (scorer)")
    p.add_argument("--batch", type=int, default=32, help="agents per optimiser step, all "
                   "processes together")
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--weight-decay", type=float, default=1e-4)
    p.add_argument("--clip", type=float, default=1.0, help="gradient-norm clip (0 = off)")
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads per process")
    p.add_argument("--checkpoint-every", type=float, default=120, help="seconds")
    p.add_argument("--max-minutes", type=float, default=0)
    p.add_argument("--stop-after-steps", type=int, default=0)
    p.add_argument("--limit", type=int, default=0)
    p.add_argument("--val-limit", type=int, default=1000)
    p.add_argument("--samples", type=int, default=100, help="stage 2: M candidates per agent")
    p.add_argument("--steps", type=int, default=10, help="stage 2: DDIM steps to draw them")
    p.add_argument("--tau", type=float, default=0.0, help="stage 2: target temperature (metres)")
    p.add_argument("--scorer-offsets", action="store_true",
                   help="stage 2: a fresh scorer that also sees each candidate's offset from the "
                        "mean (not in the paper)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    a = p.parse_args(argv)
    if not a.scene and (not a.data or not a.fold):
        p.error("training data: pass --data DIR --fold F (or --scene FILE)")
    if a.batch < 1:
        p.error("--batch: must be at least 1")
    if not a.lr > 0:
        p.error("--lr: must be > 0")
    if a.stage == "scorer" and not a.init:
        p.error("--init: stage 2 needs the stage-1 weights (a run with --stage denoiser)")
    return a


# ---------------------------------------------------------------- processes

class World:
    def __init__(self, device_flag):
        self.size = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", "0"))
        use_cuda = device_flag == "cuda" or (device_flag == "auto" and torch.cuda.is_available())
        if device_flag == "cuda" and not torch.cuda.is_available():
            raise TrainError("--device cuda: no CUDA device visible")
        self.device = torch.device(f"cuda:{local}" if use_cuda else "cpu")
        if use_cuda:
            torch.cuda.set_device(self.device)
        self.distributed = self.size > 1
        if self.distributed:
            dist.init_process_group("nccl" if use_cuda else "gloo",
                                    timeout=datetime.timedelta(minutes=30))

    @property
    def main(self):
        return self.rank == 0

    def shard(self, n):
        """This process's contiguous part of n global items."""
        bounds = np.linspace(0, n, self.size + 1).round().astype(int)
        return int(bounds[self.rank]), int(bounds[self.rank + 1])

    def sum(self, values):
        t = torch.tensor(values, dtype=torch.float64, device=self.device)
        if self.distributed:
            dist.all_reduce(t)
        return t.tolist()

    def barrier(self):
        if self.distributed:
            dist.barrier()


# ---------------------------------------------------------------- data

def spread(refs, limit):
    """Every n-th window, so a limited run still sees the whole split."""
    if limit <= 0 or len(refs) <= limit:
        return refs
    step = len(refs) / limit
    return [refs[int(i * step)] for i in range(limit)]


def load_agents(args, split, c, limit):
    if args.scene:
        scenes = [data.read_scene_json(args.scene)]
    else:
        scenes = data.load_split(args.data, args.fold, split)
    refs = spread(data.enumerate_windows(scenes, c.T_p, c.T_f, require_future=True), limit)
    inputs = []
    for r in refs:
        s = data.build_sample(scenes, r, c.T_p, c.T_f, c.neighbour_radius)
        inputs.append(data.make_model_input(s, data.make_agent_frame(s.history)))
    if not inputs:
        where = args.scene or args.fold
        raise TrainError(f"no {split} windows of {c.T_p + c.T_f} steps in {where}")
    return inputs


def rms_displacement(inputs):
    """RMS of every future displacement component, summed in window order as the C++ does
    (np.cumsum is sequential, np.sum is not), so data_scale agrees to the last bit."""
    y = np.concatenate([i["y"].reshape(-1) for i in inputs]).astype(np.float64)
    sq = float(np.cumsum(y * y)[-1]) if y.size else 0.0
    n = y.size
    rms = math.sqrt(sq / n) if n else 1.0
    return rms if rms > 1e-6 else 1.0


def epoch_order(n, seed, epoch):
    order = list(range(n))
    rng = Rng(hash_key(seed, 0x5EED0F0E7C4, epoch))
    for i in range(n, 1, -1):
        j = rng.below(i)
        order[i - 1], order[j] = order[j], order[i - 1]
    return order


def y0_model_units(inputs, c):
    """y / data_scale as the C++ trainer: float y times float(1/data_scale)."""
    inv = np.float32(1.0 / c.data_scale)
    return np.stack([i["y"] * inv for i in inputs]).astype(np.float32)


class DiceDraws:
    """η ~ U{1..H} and ε ~ N(0, I) exactly as the C++ trainer draws them (`fill_denoiser_batch`:
    per agent `1 + rng.below(H)`, then T_f·2 × `float(rng.normal())` from one `dice::Rng`),
    so a Python run sees the same noise as `dice train` and its validation loss is computed on
    the same draws. Every process replays the whole global batch and keeps its share."""

    def __init__(self, state):
        self.state = state & MASK64

    def take(self, n, c):
        per_agent = 1 + 2 * c.T_f * 2            # one for η, two uniforms per normal
        k = np.arange(1, n * per_agent + 1, dtype=np.uint64)
        with np.errstate(over="ignore"):
            h = _splitmix64_np(np.uint64(self.state) + np.uint64(GOLDEN) * k)
        self.state = (self.state + GOLDEN * n * per_agent) & MASK64
        h = h.reshape(n, per_agent)
        eta = (h[:, 0] % np.uint64(c.H)).astype(np.int64) + 1
        u = ((h[:, 1:] >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)
        u1, u2 = u[:, 0::2], u[:, 1::2]
        log, cos = np.frompyfunc(math.log, 1, 1), np.frompyfunc(math.cos, 1, 1)
        normal = np.sqrt(-2.0 * log(u1).astype(np.float64)) * \
            cos(6.283185307179586 * u2).astype(np.float64)
        return (torch.from_numpy(eta),
                torch.from_numpy(normal.astype(np.float32).reshape(n, c.T_f, 2)))


def q_sample(y0, eps, eta, sqrt_ab, sqrt_1m_ab):
    """√ᾱ y0 + √(1−ᾱ) ε in double, then float (as core/sampling/diffusion.cpp q_sample)."""
    a = sqrt_ab[eta][:, None, None]
    b = sqrt_1m_ab[eta][:, None, None]
    return (a * y0.double() + b * eps.double()).float()


def scheduled_lr(lr, step, warmup, total, final_fraction=0.01):
    if warmup > 0 and step < warmup:
        return lr * (step + 1) / warmup
    if total <= warmup:
        return lr
    progress = min(1.0, (step - warmup) / (total - warmup))
    return lr * (final_fraction + (1.0 - final_fraction) * 0.5 * (1.0 + math.cos(math.pi * progress)))


# ---------------------------------------------------------------- stage 2 candidates

@torch.no_grad()
def draw_candidates(net, inputs, args, directory, tag, world):
    """M DDIM samples (η_DDIM = 0) per agent from the frozen model, agent a's noise seeded by
    hash_key(seed, 0xca4d1da7e5, a) as `dice train`. Chunks of 256 agents are cached under
    OUT.samples/ with the C++ trainer's names and keys; each process draws its share."""
    c = net.config
    M, T = args.samples, c.T_f
    if c.H % args.steps != 0:
        raise TrainError(f"--steps: γ = H/S must be an integer (H = {c.H})")
    gamma = c.H // args.steps
    schedule = Schedule.of(c)
    A = len(inputs)
    chunk = 256
    os.makedirs(directory, exist_ok=True)
    dev = world.device
    paths = []
    for ci, first in enumerate(range(0, A, chunk)):
        n = min(chunk, A - first)
        path = os.path.join(directory, f"{tag}_{ci}.safetensors")
        key = json.dumps({"count": n, "first": first, "init": args.init, "samples": M,
                          "seed": args.seed, "steps": args.steps}, separators=(",", ":"))
        paths.append((path, key, first, n))
        if ci % world.size != world.rank or _cached(path, key):
            continue
        batch = data.collate(inputs[first:first + n], c.data_scale, dev)
        ctx = net.encoder(batch)                                          # [n, dc]
        noise = np.concatenate([
            normal_fill(T * 2, hash_key(args.seed, 0xCA4D1DA7E5, first + a), np.arange(M),
                        exact=False) for a in range(n)])
        y = torch.from_numpy(noise).reshape(n * M, T, 2).to(dev)
        rows_ctx = ctx.repeat_interleave(M, dim=0)
        for eta in range(c.H, gamma - 1, -gamma):
            ab, ab_next = schedule.alpha_bar[eta], schedule.alpha_bar[eta - gamma]
            eps = net.denoiser(y, torch.full((n * M,), eta, dtype=torch.long, device=dev),
                               rows_ctx).double()
            x0 = (y.double() - math.sqrt(1.0 - ab) * eps) / math.sqrt(ab)
            y = (math.sqrt(ab_next) * x0 + math.sqrt(1.0 - ab_next) * eps).float()
        traj = torch.cumsum(c.data_scale * y.double().reshape(n, M, T, 2), dim=2).float()
        safetensors_io.write(path, {"context": ctx.cpu().numpy(), "traj": traj.cpu().numpy()},
                             {"key": key})
    world.barrier()
    contexts, trajs = [], []
    for path, key, first, n in paths:
        tensors, meta = safetensors_io.read(path)
        if meta.get("key") != key:
            raise TrainError(f"{path}: candidate chunk was drawn for other settings")
        contexts.append(tensors["context"])
        trajs.append(tensors["traj"])
    context, traj = np.concatenate(contexts), np.concatenate(trajs)
    truth = np.stack([np.cumsum(i["y"].astype(np.float64), axis=0) for i in inputs]
                     ).astype(np.float32)
    target = np.stack([metrics.scorer_target(traj[a], truth[a], c.lam, c.tau) for a in range(A)])
    return {"context": context, "traj": traj, "truth": truth, "target": target}


def _cached(path, key):
    if not os.path.exists(path):
        return False
    try:
        return safetensors_io.read(path)[1].get("key") == key
    except safetensors_io.SafetensorsError:
        return False


# ---------------------------------------------------------------- checkpoints

def fingerprint(args, epochs):
    return {"stage": args.stage, "fold": args.fold or "", "scene": args.scene or "",
            "config": args.config, "init": args.init, "epochs": epochs, "batch": args.batch,
            "lr": args.lr, "weight_decay": args.weight_decay, "clip": args.clip,
            "warmup": args.warmup, "seed": args.seed, "limit": args.limit,
            "val_limit": args.val_limit, "samples": args.samples, "steps": args.steps,
            "tau": args.tau, "scorer_offsets": args.scorer_offsets}


def save_checkpoint(path, net, opt, state, options):
    """OUT.torch.ckpt: the weights and AdamW's moments as tensors, everything else as JSON."""
    sd = opt.state_dict()
    moments, values = {}, {}
    for index, entry in sd["state"].items():
        for key, value in entry.items():
            if isinstance(value, torch.Tensor):
                moments.setdefault(index, {})[key] = value
            else:
                values.setdefault(str(index), {})[key] = value
    buffer = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, "options": json.dumps(options),
                "state": json.dumps(dict(state)), "config": net.config.to_json_text(),
                "model": {k: v.cpu() for k, v in net.state_dict().items()},
                "optimizer_state": moments, "optimizer_values": json.dumps(values),
                "optimizer_groups": json.dumps(sd["param_groups"])}, buffer)
    safetensors_io.write_atomic(path, buffer.getvalue())


def load_checkpoint(path, net, opt, options, device):
    """Restores net and opt from OUT.torch.ckpt (torch.load(weights_only=True), every field
    checked); returns the training state. TrainError, one line naming the file and the field."""
    def fail(what):
        raise TrainError(f"{path}: {what}")

    try:
        blob = files.read_regular(path, files.MAX_TORCH_FILE_BYTES)
    except files.FileError as e:
        raise TrainError(str(e)) from None
    try:
        ck = torch_load_bytes(blob, path, map_location=device)
    except WeightsError as e:
        for old in OLD_CHECKPOINT_FORMATS:
            if old.encode() in blob:
                fail(f"is a {old} checkpoint, written by an older version of this trainer "
                     "that pickled more than torch.load(weights_only=True) reads; start "
                     "without --resume")
        raise TrainError(str(e)) from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        fail(f'not a dice_torch training checkpoint (expected "format": "{CHECKPOINT_FORMAT}")')

    def text_field(key, kind):
        if key not in ck:
            fail(f'lacks "{key}"')
        if not isinstance(ck[key], str):
            fail(f'"{key}" must be JSON text')
        try:
            value = json.loads(ck[key])
        except (ValueError, RecursionError) as e:
            fail(f'"{key}" is not valid JSON ({" ".join(str(e).split())[:100]})')
        if not isinstance(value, kind):
            fail(f'"{key}" must be a JSON {"object" if kind is dict else "array"}')
        return value

    saved = text_field("options", dict)
    for key, value in options.items():
        if saved.get(key) != value:
            raise TrainError(f"{path}: was written with {key} = {saved.get(key)!r}, this "
                             f"run has {value!r}; pass the same flags to resume, or start "
                             "without --resume")
    state = text_field("state", dict)
    for key in STATE_FIELDS:
        if key not in state:
            fail(f'state lacks "{key}"')
    for key in ("epoch", "step_in_epoch", "global_step"):
        v = state[key]
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            fail(f"state.{key}: expected an integer ≥ 0, found {json.dumps(v)}")
    if state["epoch"] > options["epochs"]:
        fail(f"state.epoch: expected an integer in [0, {options['epochs']}], found "
             f"{state['epoch']}")
    v = state["data_rng"]
    if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v < 1 << 64:
        fail(f"state.data_rng: expected a 64-bit unsigned integer, found {json.dumps(v)}")
    for key in ("elapsed", "last_val"):
        v = state[key]
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or \
                (key == "elapsed" and v < 0):
            fail(f"state.{key}: expected a finite number{' ≥ 0' if key == 'elapsed' else ''}, "
                 f"found {json.dumps(v)}")
    if not isinstance(ck.get("config"), str):
        fail('"config" must be the model config JSON text')
    config = ModelConfig.from_json_text(ck["config"], path)
    ours = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    if param_shapes(config) != ours:
        fail("its model config sizes other tensors than this run's model; pass the same flags "
             "to resume, or start without --resume")
    check_torch_tensors(ck.get("model"), path, "model")
    model = ck["model"]
    for name, shape in ours.items():
        if name not in model:
            fail(f"model: tensor {name} is missing")
        if tuple(model[name].shape) != shape:
            fail(f"model: tensor {name} has shape {list(model[name].shape)}, expected "
                 f"{list(shape)}")
        if model[name].dtype != torch.float32 or not bool(torch.isfinite(model[name]).all()):
            fail(f"model: tensor {name} must hold finite float32 values")
    for name in model:
        if name not in ours:
            fail(f"model: unexpected tensor {name}")

    params = [p for g in opt.param_groups for p in g["params"]]
    moments = ck.get("optimizer_state")
    if not isinstance(moments, dict):
        fail('"optimizer_state" must be a dict')
    for index, entry in moments.items():
        if not isinstance(index, int) or isinstance(index, bool) or \
                not 0 <= index < len(params):
            fail(f"optimizer_state: parameter index {index!r} is not one of this run's "
                 f"{len(params)}")
        check_torch_tensors(entry, path, f"optimizer_state[{index}]")
        for key, t in entry.items():
            # AdamW's step count: a scalar, or one value when capturable (CUDA graphs)
            shape = tuple(t.shape) if key == "step" and t.numel() == 1 else \
                () if key == "step" else tuple(params[index].shape)
            if tuple(t.shape) != shape or t.dtype != torch.float32 or \
                    not bool(torch.isfinite(t).all()):
                fail(f"optimizer_state[{index}].{key}: expected finite float32 values of shape "
                     f"{list(shape)}, found {str(t.dtype).replace('torch.', '')} "
                     f"{list(t.shape)}")
            if key == "exp_avg_sq" and bool((t < 0).any()):
                fail(f"optimizer_state[{index}].exp_avg_sq: a second moment is negative")
    values = text_field("optimizer_values", dict)
    groups = text_field("optimizer_groups", list)
    optimizer_state = {i: dict(e) for i, e in moments.items()}
    for index, entry in values.items():
        if not index.isdigit() or int(index) not in optimizer_state or \
                not isinstance(entry, dict):
            fail(f"optimizer_values: entry {index!r} names no parameter with a saved state")
        optimizer_state[int(index)].update(entry)
    for g in groups:
        if not isinstance(g, dict):
            fail("optimizer_groups: each group must be an object")
        if isinstance(g.get("betas"), list):
            g["betas"] = tuple(g["betas"])
    net.config = config
    net.load_state_dict(model, strict=True)
    try:
        opt.load_state_dict({"state": optimizer_state, "param_groups": groups})
    except (ValueError, KeyError, TypeError) as e:
        fail(f"optimizer state does not fit this run's optimizer ({' '.join(str(e).split())})")
    return state


class JsonLog:
    """OUT.log.jsonl, appended to line by line (files.open_append: links followed, a character
    device written through, a FIFO only with a reader)."""

    def __init__(self, path, enabled):
        self.path, self.enabled = path, enabled
        self.fd = files.open_append(path, "training log") if enabled else None

    def write(self, entry):
        if self.enabled:
            files.append(self.fd, self.path, (json.dumps(entry) + "\n").encode(), "training log")


# ---------------------------------------------------------------- model setup

def build_model(args, world):
    """(net, train inputs): a fresh, continued (--init) or stage-2 model."""
    stage1 = args.stage == "denoiser"
    if stage1 and not args.init:
        if args.config == "tiny":
            c = ModelConfig.tiny()
        elif args.config == "paper":
            c = ModelConfig.paper()
        else:
            c = ModelConfig.from_json_text(
                files.read_text(args.config, files.MAX_CONFIG_BYTES), args.config)
        inputs = load_agents(args, "train", c, args.limit)
        c.data_scale = rms_displacement(inputs)
        if args.scene:
            c.dt = data.read_scene_json(args.scene).dt
        c.name = f"dice-{'scene' if args.scene else args.fold}-{os.path.basename(args.config)}"
        net = init_like_dice(DiceNet(c), args.seed)
        return net, inputs
    net = load_model(args.init).train()
    if not stage1:
        c = net.config
        if c.scorer_design != "paper":
            # The modules mirror the residual scorer for inference; this trainer's candidate
            # cache lacks the agents' histories its constant-velocity features read.
            raise TrainError(f"{args.init}: scorer_design \"{c.scorer_design}\": dice_torch.train "
                             "trains the paper scorer only; train this one with `dice train "
                             "--stage scorer --scorer-design residual`")
        if args.tau > 0:
            net.config = c = c.copy(tau=args.tau)
        if args.scorer_offsets and not c.scorer_offsets:
            wide = init_like_dice(DiceNet(c.copy(scorer_offsets=True)), args.seed)
            frozen = {k: v for k, v in net.state_dict().items() if not k.startswith("scorer.")}
            wide.load_state_dict({**wide.state_dict(), **frozen}, strict=True)
            net = wide
    inputs = load_agents(args, "train", net.config, args.limit)
    return net, inputs


def set_dropout_seed(seed, rank, step):
    torch.manual_seed(hash_key(seed, 0xD80900 + rank, step) & MASK63)


# ---------------------------------------------------------------- the run

def train(args):
    torch.set_num_threads(max(1, args.threads))
    world = World(args.device)
    start = time.time()
    stage1 = args.stage == "denoiser"
    epochs = args.epochs if args.epochs > 0 else (80 if stage1 else 20)
    ckpt_path = args.out + ".torch.ckpt"
    log_path = args.out + ".log.jsonl"
    inputs = [("--init file", args.init), ("--scene file", args.scene)]
    if args.config not in ("tiny", "paper"):
        inputs.append(("--config file", args.config))
    for output, name in ((args.out, "--out file"), (ckpt_path, "checkpoint"),
                         (log_path, "training log")):
        files.refuse_same(output, inputs, name)
    # Two trainings on one --out would overwrite each other's weights, checkpoint and log: the
    # lock of `dice train` (OUT.lock, flock), held by process 0 until the run ends.
    lock = files.FileLock(args.out + ".lock", f"--out {args.out}") if world.main else None
    log = JsonLog(log_path, world.main)

    net, train_inputs = build_model(args, world)
    c = net.config
    if args.scene:
        val_inputs = train_inputs[:args.val_limit] if args.val_limit > 0 else train_inputs
    else:
        val_inputs = load_agents(args, "val", c, args.val_limit)
    net.to(world.device)
    prefixes = ("encoder.", "denoiser.") if stage1 else ("scorer.",)
    decayed = decays(net)
    groups = [{"params": [], "weight_decay": args.weight_decay}, {"params": [], "weight_decay": 0.0}]
    for name, p in net.named_parameters():
        trains = name.startswith(prefixes)
        p.requires_grad_(trains)
        if trains:
            groups[0 if name in decayed else 1]["params"].append(p)
    opt = torch.optim.AdamW(groups, lr=args.lr, betas=(0.9, 0.999), eps=1e-8)
    trained = [p for g in groups for p in g["params"]]
    options = fingerprint(args, epochs)

    state = {"epoch": 0, "step_in_epoch": 0, "global_step": 0, "elapsed": 0.0, "last_val": 0.0,
             "data_rng": hash_key(args.seed, DATA_SALT, 0)}
    if args.resume and os.path.exists(ckpt_path):
        state = load_checkpoint(ckpt_path, net, opt, options, world.device)
        c = net.config
        log.write({"event": "resume", "epoch": state["epoch"], "global_step": state["global_step"],
                   "processes": world.size})
    else:
        log.write({"event": "start", "stage": args.stage, "options": options,
                   "train_agents": len(train_inputs), "val_agents": len(val_inputs),
                   "data_scale": c.data_scale, "processes": world.size,
                   "device": str(world.device)})

    module = net.denoiser if stage1 else net.scorer
    if stage1:
        # One module holds both trained parts, so DDP sees a single forward per step.
        module = _Stage1(net)
    else:
        net.encoder.eval()
        net.denoiser.eval()
    ddp = DDP(module, device_ids=[world.device.index] if world.device.type == "cuda" else None) \
        if world.distributed else module

    schedule = Schedule.of(c)
    sqrt_ab = torch.tensor([math.sqrt(a) for a in schedule.alpha_bar], dtype=torch.float64,
                           device=world.device)
    sqrt_1m_ab = torch.tensor([math.sqrt(1.0 - a) for a in schedule.alpha_bar],
                              dtype=torch.float64, device=world.device)
    if stage1:
        train_y0 = torch.from_numpy(y0_model_units(train_inputs, c))
        val_y0 = torch.from_numpy(y0_model_units(val_inputs, c))
    else:
        base = args.out + ".samples"
        train_c = draw_candidates(net, train_inputs, args, base, "train", world)
        val_c = draw_candidates(net, val_inputs, args, base, "val", world)

    A = len(train_inputs)
    steps_per_epoch = (A + args.batch - 1) // args.batch
    total_steps = steps_per_epoch * epochs
    elapsed_before = state["elapsed"]
    last_ckpt = time.time()

    def checkpoint():
        nonlocal last_ckpt
        state["elapsed"] = elapsed_before + time.time() - start
        if world.main:
            save_checkpoint(ckpt_path, net, opt, state, options)
        last_ckpt = time.time()

    def stage1_loss(idx, draws, training):
        lo, hi = world.shard(len(idx))
        eta, eps = draws.take(len(idx), c)
        # A process with no agent of this batch still runs one (weight 0): DDP needs every
        # process in every backward.
        mine = list(range(lo, hi)) or [0]
        weight = (hi - lo) > 0
        sel = [idx[i] for i in mine]
        batch = data.collate([train_inputs[i] if training else val_inputs[i] for i in sel],
                             c.data_scale, world.device)
        y0 = (train_y0 if training else val_y0)[sel].to(world.device)
        e = eps[mine].to(world.device)
        et = eta[mine].to(world.device)
        y_eta = q_sample(y0, e, et, sqrt_ab, sqrt_1m_ab)
        eps_hat = (ddp if training else module)(batch, y_eta, et)
        sq = ((eps_hat - e) ** 2).sum() * float(weight)
        return sq, (hi - lo) * c.T_f * 2

    def stage2_loss(cands, idx, training):
        lo, hi = world.shard(len(idx))
        sel = [idx[i] for i in range(lo, hi)] or [idx[0]]
        weight = float(hi > lo)
        traj = torch.from_numpy(cands["traj"][sel]).to(world.device)
        ctx = torch.from_numpy(cands["context"][sel]).to(world.device)
        target = torch.from_numpy(cands["target"][sel]).to(world.device)
        scores = (ddp if training else module)(traj, ctx)
        ce = -(target * F.log_softmax(scores, dim=-1)).sum() * weight
        return ce, hi - lo, scores.detach().cpu().numpy(), sel

    def validate():
        module.eval()
        with torch.no_grad():
            if stage1:
                total, count = 0.0, 0
                order = list(range(len(val_inputs)))
                # The same η and ε every epoch (and as `dice train` validates).
                draws = DiceDraws(hash_key(args.seed, VAL_SALT, 0))
                for first in range(0, len(order), args.batch):
                    sq, n = stage1_loss(order[first:first + args.batch], draws, False)
                    total += float(sq)
                    count += n
                total, count = world.sum([total, count])
                result = {"val_loss": total / max(count, 1)}
            else:
                total = count = corr = corr_n = 0.0
                order = list(range(len(val_inputs)))
                for first in range(0, len(order), args.batch):
                    idx = order[first:first + args.batch]
                    ce, n, scores, sel = stage2_loss(val_c, idx, False)
                    total += float(ce)
                    count += n
                    for row, a in zip(scores[:n], sel[:n]):
                        err = metrics.point_errors(val_c["traj"][a], val_c["truth"][a][None])
                        psi = err.mean(axis=1) + c.lam * err[:, -1]
                        r = metrics.spearman(row.tolist(), (-psi).tolist())
                        if math.isfinite(r):
                            corr += r
                            corr_n += 1
                total, count, corr, corr_n = world.sum([total, count, corr, corr_n])
                result = {"val_loss": total / max(count, 1),
                          "val_rank_corr": corr / corr_n if corr_n else None}
        module.train()
        if not stage1:
            net.encoder.eval()
            net.denoiser.eval()
        return result

    module.train()
    if not stage1:
        net.encoder.eval()
        net.denoiser.eval()
    stopped = False
    loop_start = time.time()
    agents_done = 0
    while state["epoch"] < epochs and not stopped:
        order = epoch_order(A, args.seed, state["epoch"])
        loss_sum, loss_n = 0.0, 0
        while state["step_in_epoch"] < steps_per_epoch:
            first = state["step_in_epoch"] * args.batch
            idx = order[first:first + args.batch]
            n = len(idx)
            step = state["global_step"]
            set_dropout_seed(args.seed, world.rank, step)
            if stage1:
                draws = DiceDraws(state["data_rng"])
                sq, _ = stage1_loss(idx, draws, True)
                state["data_rng"] = draws.state
                # DDP averages over processes: scale so the result is the mean over the batch.
                loss = sq * (world.size / (n * c.T_f * 2))
            else:
                ce, _, _, _ = stage2_loss(train_c, idx, True)
                loss = ce * (world.size / n)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            (batch_loss,) = world.sum([float(loss.detach()) / world.size])
            if not math.isfinite(batch_loss):
                raise TrainError(f"training diverged at epoch {state['epoch']} step "
                                 f"{state['step_in_epoch']} (loss {batch_loss}); lower --lr or "
                                 "resume from the last checkpoint")
            grad_norm = float(torch.nn.utils.clip_grad_norm_(
                trained, args.clip if args.clip > 0 else float("inf")))
            lr = scheduled_lr(args.lr, step, args.warmup, total_steps)
            for g in opt.param_groups:
                g["lr"] = lr
            opt.step()
            state["global_step"] += 1
            state["step_in_epoch"] += 1
            agents_done += n
            loss_sum += batch_loss * n
            loss_n += n
            rate = agents_done / max(1e-9, time.time() - loop_start)
            if state["global_step"] % 50 == 0:
                log.write({"epoch": state["epoch"], "step": state["step_in_epoch"] - 1,
                           "global_step": state["global_step"], "loss": batch_loss, "lr": lr,
                           "grad_norm": grad_norm, "agents_per_s": rate})
                if world.main:
                    print(f"epoch {state['epoch'] + 1}/{epochs} step {state['step_in_epoch']}/"
                          f"{steps_per_epoch} loss {loss_sum / loss_n:.4f} {rate:.0f} agents/s",
                          flush=True)
            out_of_time = args.max_minutes > 0 and time.time() - start > 60 * args.max_minutes
            (out_of_time,) = world.sum([float(out_of_time)])  # every process stops together
            if out_of_time or (args.stop_after_steps > 0
                               and state["global_step"] >= args.stop_after_steps):
                checkpoint()
                log.write({"event": "stop", "epoch": state["epoch"],
                           "global_step": state["global_step"]})
                stopped = True
                break
            if time.time() - last_ckpt > args.checkpoint_every:
                checkpoint()
        if stopped and state["step_in_epoch"] < steps_per_epoch:
            break
        entry = {"event": "epoch", "epoch": state["epoch"],
                 "train_loss": loss_sum / loss_n if loss_n else 0.0}
        entry.update(validate())
        state["last_val"] = entry["val_loss"]
        entry["seconds"] = elapsed_before + time.time() - start
        log.write(entry)
        if world.main:
            print(json.dumps(entry), flush=True)
        state["epoch"] += 1
        state["step_in_epoch"] = 0
        checkpoint()
    finished = state["epoch"] >= epochs
    if finished and world.main:
        net.config_text = None
        net.selection_text = None  # an ω chosen for the weights trained from is no choice here
        save_model(net, args.out)
        log.write({"event": "finished", "epochs": epochs, "global_step": state["global_step"],
                   "val_loss": state["last_val"],
                   "seconds": elapsed_before + time.time() - start})
        print(f"wrote {args.out} ({epochs} epochs, {state['global_step']} steps, "
              f"{world.size} processes)", flush=True)
    elif world.main:
        print(f"stopped at epoch {state['epoch']} step {state['step_in_epoch']}; resume with "
              f"--resume ({ckpt_path})", flush=True)
    world.barrier()
    if world.distributed:
        dist.destroy_process_group()
    if lock is not None:
        lock.release()


class _Stage1(torch.nn.Module):
    """Encoder + denoiser as one module: ε̂(y_η, η, f_ξ(history, neighbours))."""

    def __init__(self, net):
        super().__init__()
        self.encoder, self.denoiser = net.encoder, net.denoiser

    def forward(self, batch, y_eta, eta):
        return self.denoiser(y_eta, eta, self.encoder(batch))


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        train(args)
    except (TrainError, WeightsError, data.DataError, safetensors_io.SafetensorsError,
            ValueError, OSError) as e:
        print(f"{program_name('dice_torch.train')}: {e}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
