"""Scenes, windows, samples and agent-frame model inputs, as the C++ builds them
(core/data/dataset.cpp, core/data/scene.cpp, core/data/frames.cpp; docs/scene.md)."""
import json
import math
import os
from dataclasses import dataclass, field
from functools import reduce

import numpy as np
import torch

from . import files

ETH_UCY_DT = 0.4
ETH_UCY_FRAME_STEP = 10
RECORDINGS = ["biwi_eth", "biwi_hotel", "crowds_zara01", "crowds_zara02", "crowds_zara03",
              "students001", "students003", "uni_examples"]
FOLDS = {"eth": ["biwi_eth"], "hotel": ["biwi_hotel"], "univ": ["students001", "students003"],
         "zara1": ["crowds_zara01"], "zara2": ["crowds_zara02"]}


class DataError(ValueError):
    """One line naming the file and the line or field."""


@dataclass
class Agent:
    id: int
    points: list  # [(frame, x, y)] sorted by frame
    type: str = "pedestrian"


@dataclass
class Scene:
    name: str
    dt: float
    frame_step: int
    agents: list
    lanes: list = field(default_factory=list)  # [(id, [(x, y), ...])]


# ---------------------------------------------------------------- ETH/UCY text

def _integral(token):
    try:
        return int(token)
    except ValueError:
        pass
    try:
        v = float(token)
    except ValueError:
        return None
    if not math.isfinite(v) or v != math.floor(v) or abs(v) > 9.0e15:
        return None
    return int(v)


def _read_text(path, max_bytes, errors="strict"):
    try:
        return files.read_text(path, max_bytes, errors)
    except files.FileError as e:
        raise DataError(str(e)) from None


def read_eth_ucy(path):
    text = _read_text(path, files.MAX_ETH_UCY_BYTES, errors="replace")
    rows = []
    names = ["frame id", "agent id", "x", "y"]
    for line_no, line in enumerate(text.split("\n"), start=1):
        fields = line.split()
        if not fields:
            continue
        where = f"{path}:{line_no}: "
        if len(fields) != 4:
            raise DataError(where + f"expected 4 fields `frame agent x y`, found {len(fields)}")
        ids = []
        for k in range(2):
            v = _integral(fields[k])
            if v is None:
                raise DataError(where + f"{names[k]}: expected an integer, found '{fields[k]}'")
            ids.append(v)
        coords = []
        for k in range(2, 4):
            try:
                v = float(fields[k])
            except ValueError:
                raise DataError(where + f"{names[k]}: expected a number, found '{fields[k]}'")
            if not math.isfinite(v):
                raise DataError(where + f"{names[k]}: expected a finite number, found "
                                f"'{fields[k]}'")
            coords.append(v)
        rows.append((ids[0], ids[1], coords[0], coords[1], line_no))
    if not rows:
        raise DataError(f"{path}: no observations (expected lines `frame agent x y`)")
    tracks = {}
    for row in rows:
        tracks.setdefault(row[1], []).append(row)
    step = 0
    duplicate = None
    for agent_id in tracks:
        track = sorted(tracks[agent_id], key=lambda r: r[0])  # stable: file order on ties
        tracks[agent_id] = track
        for a, b in zip(track, track[1:]):
            if b[0] == a[0]:
                if duplicate is None or b[4] < duplicate[0][4]:
                    duplicate = (b, a)
            else:
                step = math.gcd(step, b[0] - a[0])
    if duplicate:
        later, first = duplicate
        raise DataError(f"{path}:{later[4]}: duplicate row for agent {later[1]} at frame "
                        f"{later[0]} (first at line {first[4]})")
    from_tracks = step > 0
    if not from_tracks:
        frames = sorted(r[0] for r in rows)
        step = reduce(math.gcd, (b - a for a, b in zip(frames, frames[1:])), 0) or \
            ETH_UCY_FRAME_STEP
    origin = rows[0][0]
    for r in rows:
        if (r[0] - origin) % step != 0:
            basis = "within tracks" if from_tracks else "between frames"
            raise DataError(f"{path}:{r[4]}: frame id {r[0]} is off the frame grid {origin} + "
                            f"k*{step} (frame step = gcd of frame differences {basis})")
    agents = [Agent(i, [(r[0], r[2], r[3]) for r in tracks[i]]) for i in sorted(tracks)]
    name = os.path.splitext(os.path.basename(path))[0]
    return Scene(name, ETH_UCY_DT, step, agents)


def fold_files(fold, split):
    if fold not in FOLDS:
        raise DataError(f"unknown fold '{fold}' (valid folds: {', '.join(FOLDS)})")
    if split not in ("train", "val", "test"):
        raise DataError(f"unknown split '{split}' (expected train, val or test)")
    held = FOLDS[fold]
    if split == "test":
        return [f"all_data/{r}.txt" for r in RECORDINGS if r in held]
    return [f"{split}/{r}_{split}.txt" for r in RECORDINGS if r not in held]


def load_split(data_dir, fold, split):
    if not data_dir:
        raise DataError("no ETH/UCY data directory given (pass the data directory or set "
                        "DICE_DATA)")
    if not os.path.isdir(data_dir):
        raise DataError(f"{data_dir}: ETH/UCY data directory not found")
    scenes = []
    for rel in fold_files(fold, split):
        path = os.path.join(data_dir, rel)
        if not os.path.isfile(path):
            raise DataError(f"{path}: ETH/UCY file not found (needed by fold {fold}, split "
                            f"{split})")
        scenes.append(read_eth_ucy(path))
    return scenes


# ---------------------------------------------------------------- scene JSON

def read_scene_json(path):
    return parse_scene_json(_read_text(path, files.MAX_SCENE_BYTES), path)


def parse_scene_json(text, source):
    def fail(where, what):
        raise DataError(f"{source}: " + (f"{where}: " if where else "") + what)

    def kind(v):
        if v is None:
            return "null"
        if isinstance(v, bool):
            return "a boolean"
        if isinstance(v, (int, float)):
            return "a number" if math.isfinite(v) else "a non-finite number"
        return {str: "a string", list: "an array", dict: "an object"}[type(v)]

    def number(v, where):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            fail(where, f"expected a finite number, found {kind(v)}")
        return float(v)

    def integer(v, where):
        if isinstance(v, int) and not isinstance(v, bool):
            return v
        if isinstance(v, float) and math.isfinite(v) and v == math.floor(v) and abs(v) < 9.0e15:
            return int(v)
        fail(where, f"expected an integer, found {json.dumps(v) if kind(v) == 'a number' else kind(v)}")

    def member(obj, where, key):
        if key not in obj:
            fail(where, f'missing field "{key}"')
        return obj[key]

    def known(obj, where, keys):
        for k in obj:
            if k not in keys:
                fail(where, f'unknown field "{k}" (this reader knows format dice-scene version 1)')

    try:
        root = json.loads(text, parse_constant=lambda c: float(c))
    except ValueError as e:
        fail("", f"invalid JSON ({e})")
    except RecursionError:
        fail("", "invalid JSON (nested too deeply)")
    if not isinstance(root, dict):
        fail("", f"expected a JSON object at the top, found {kind(root)}")
    known(root, "", {"format", "version", "name", "dt", "frame_step", "agents", "lanes"})
    if member(root, "", "format") != "dice-scene":
        fail("format", f'expected "dice-scene", found {json.dumps(root["format"])}')
    version = member(root, "", "version")
    if isinstance(version, bool) or not isinstance(version, (int, float)) or version != 1:
        fail("version", f"unsupported version {json.dumps(version)} (this reader reads version 1)")
    name = root.get("name", os.path.splitext(os.path.basename(source))[0])
    if not isinstance(name, str):
        fail("name", f"expected a string, found {kind(name)}")
    dt = number(member(root, "", "dt"), "dt")
    if not dt > 0:
        fail("dt", f"expected a positive time step in seconds, found {json.dumps(root['dt'])}")
    frame_step = integer(root.get("frame_step", 1), "frame_step")
    if frame_step <= 0:
        fail("frame_step", f"expected a positive integer, found {frame_step}")
    agents_json = member(root, "", "agents")
    if not isinstance(agents_json, list):
        fail("agents", f"expected an array of agents, found {kind(agents_json)}")
    agents, ids, grid = [], set(), None
    for a, aj in enumerate(agents_json):
        at = f"agents[{a}]"
        if not isinstance(aj, dict):
            fail(at, f"expected an agent object, found {kind(aj)}")
        known(aj, at, {"id", "type", "track"})
        agent_id = integer(member(aj, at, "id"), at + ".id")
        if agent_id in ids:
            fail(at + ".id", f"duplicate agent id {agent_id}")
        ids.add(agent_id)
        agent_type = aj.get("type", "pedestrian")
        if not isinstance(agent_type, str):
            fail(at + ".type", f"expected a string, found {kind(agent_type)}")
        track = member(aj, at, "track")
        if not isinstance(track, list):
            fail(at + ".track", f"expected an array of [frame, x, y], found {kind(track)}")
        if not track:
            fail(at + ".track", "expected at least one [frame, x, y] point")
        points = []
        for k, row in enumerate(track):
            pt = f"{at}.track[{k}]"
            if not isinstance(row, list) or len(row) != 3:
                fail(pt, "expected [frame, x, y] numbers")
            frame = integer(row[0], pt + "[0]")
            x, y = number(row[1], pt + "[1]"), number(row[2], pt + "[2]")
            if points and frame == points[-1][0]:
                fail(pt, f"duplicate frame {frame} in this track")
            if points and frame < points[-1][0]:
                fail(pt, f"frame {frame} comes after frame {points[-1][0]} (tracks must be sorted "
                     "by frame)")
            if grid is None:
                grid = frame
            if (frame - grid) % frame_step != 0:
                fail(pt, f"frame {frame} is not on the frame grid {grid} + k*{frame_step}")
            points.append((frame, x, y))
        agents.append(Agent(agent_id, points, agent_type))
    lanes = []
    lanes_json = root.get("lanes", [])
    if not isinstance(lanes_json, list):
        fail("lanes", f"expected an array of lanes, found {kind(lanes_json)}")
    lane_ids = set()
    for l, lj in enumerate(lanes_json):
        at = f"lanes[{l}]"
        if not isinstance(lj, dict):
            fail(at, f"expected a lane object, found {kind(lj)}")
        known(lj, at, {"id", "points"})
        lane_id = integer(member(lj, at, "id"), at + ".id")
        if lane_id in lane_ids:
            fail(at + ".id", f"duplicate lane id {lane_id}")
        lane_ids.add(lane_id)
        pts = member(lj, at, "points")
        if not isinstance(pts, list) or len(pts) < 2:
            fail(at + ".points", "expected at least 2 [x, y] points")
        out = []
        for k, p in enumerate(pts):
            where = f"{at}.points[{k}]"
            if not isinstance(p, list) or len(p) != 2:
                fail(where, "expected [x, y] numbers")
            out.append((number(p[0], where + "[0]"), number(p[1], where + "[1]")))
        lanes.append((lane_id, out))
    return Scene(name, dt, frame_step, agents, lanes)


# ---------------------------------------------------------------- windows and samples

@dataclass
class WindowRef:
    scene: int
    agent: int
    current: int
    frame: int


@dataclass
class Sample:
    scene_name: str
    agent_id: int
    frame: int
    dt: float
    history: np.ndarray           # [T_p, 2] float64 world
    future: np.ndarray            # [T_f, 2] or [0, 2]
    neighbours: list              # [(id, history [T_p, 2], valid [T_p] uint8)]
    lanes: list                   # [(id, points [n, 2])]


def enumerate_windows(scenes, T_p=8, T_f=12, require_future=True):
    """Order: scene, agent (file/id order), current step; stride one step."""
    refs = []
    for s, scene in enumerate(scenes):
        for a, agent in enumerate(scene.agents):
            frames = [p[0] for p in agent.points]
            n = len(frames)
            run_start, run_end = [0] * n, [0] * n
            for k in range(n):
                run_start[k] = run_start[k - 1] if k > 0 and frames[k] - frames[k - 1] == \
                    scene.frame_step else k
            for k in range(n - 1, -1, -1):
                run_end[k] = run_end[k + 1] if k + 1 < n and frames[k + 1] - frames[k] == \
                    scene.frame_step else k
            for c in range(n):
                if c - run_start[c] < T_p - 1:
                    continue
                if require_future and run_end[c] - c < T_f:
                    continue
                refs.append(WindowRef(s, a, c, frames[c]))
    return refs


def _fits(points, current, before, after, step):
    if current - before < 0 or current + after >= len(points):
        return False
    return all(points[k][0] - points[k - 1][0] == step
               for k in range(current - before + 1, current + after + 1))


def _scene_index(scene):
    """Per agent {frame: (x, y)}, built once per scene (windows share it)."""
    index = getattr(scene, "_by_frame", None)
    if index is None:
        index = [{p[0]: (p[1], p[2]) for p in a.points} for a in scene.agents]
        scene._by_frame = index
    return index


def build_sample(scenes, ref, T_p=8, T_f=12, neighbour_radius=10.0):
    """The window's sample: T_p history points, the T_f future when all exist, every other agent
    observed at the current frame within neighbour_radius (distance ≤ radius) of p_t, sorted by
    id, with its positions at the history frames and valid flags (0, 0 where unobserved)."""
    scene = scenes[ref.scene]
    target = scene.agents[ref.agent]
    pts = target.points
    c = ref.current
    if not _fits(pts, c, T_p - 1, 0, scene.frame_step):
        raise DataError(f"sample: scene {scene.name} agent {target.id} has no {T_p} consecutive "
                        f"history steps ending at frame {pts[c][0]}")
    first = c - T_p + 1
    history = np.array([[p[1], p[2]] for p in pts[first:c + 1]], dtype=np.float64)
    if T_f > 0 and _fits(pts, c, 0, T_f, scene.frame_step):
        future = np.array([[p[1], p[2]] for p in pts[c + 1:c + 1 + T_f]], dtype=np.float64)
    else:
        future = np.zeros((0, 2))
    frame = pts[c][0]
    here = history[-1]
    hist_frames = [p[0] for p in pts[first:c + 1]]
    neighbours = []
    for j, by_frame in enumerate(_scene_index(scene)):
        if j == ref.agent or frame not in by_frame:
            continue
        there = by_frame[frame]
        dx, dy = there[0] - here[0], there[1] - here[1]
        if math.sqrt(dx * dx + dy * dy) > neighbour_radius:
            continue
        h = np.zeros((T_p, 2))
        valid = np.zeros(T_p, dtype=np.uint8)
        for t, f in enumerate(hist_frames):
            if f in by_frame:
                h[t] = by_frame[f]
                valid[t] = 1
        neighbours.append((scene.agents[j].id, h, valid))
    neighbours.sort(key=lambda n: n[0])
    lanes = [(lid, np.array(p, dtype=np.float64)) for lid, p in scene.lanes]
    return Sample(scene.name, target.id, frame, scene.dt, history, future, neighbours, lanes)


# ---------------------------------------------------------------- agent frame and model input

@dataclass
class AgentFrame:
    origin: np.ndarray
    theta: float
    cos: float
    sin: float

    def to_local(self, v):
        """Rᵀ v for rows of v [.., 2] (double)."""
        v = np.asarray(v, dtype=np.float64)
        return np.stack([self.cos * v[..., 0] + self.sin * v[..., 1],
                         -self.sin * v[..., 0] + self.cos * v[..., 1]], axis=-1)

    def to_world(self, p):
        p = np.asarray(p, dtype=np.float64)
        return np.stack([self.cos * p[..., 0] - self.sin * p[..., 1] + self.origin[0],
                         self.sin * p[..., 0] + self.cos * p[..., 1] + self.origin[1]], axis=-1)


def make_agent_frame(history, min_step=1e-3):
    """θ = atan2 of the last history step at least min_step long; 0 if none is."""
    theta = 0.0
    for k in range(len(history) - 1, 0, -1):
        dx, dy = history[k][0] - history[k - 1][0], history[k][1] - history[k - 1][1]
        if math.sqrt(dx * dx + dy * dy) >= min_step:
            theta = math.atan2(dy, dx)
            break
    return AgentFrame(np.array(history[-1], dtype=np.float64), theta, math.cos(theta),
                      math.sin(theta))


def make_model_input(sample, frame, lane_radius=50.0):
    """float32 metres in the agent frame: x [T_p,2], y [T_f,2], nbr_disp/nbr_rel [N,T_p,2],
    nbr_valid [N,T_p], lane_vec/lane_rel [L,2] (segments with an end within lane_radius)."""
    h = sample.history
    T_p = len(h)
    x = np.zeros((T_p, 2), np.float32)
    x[1:] = frame.to_local(h[1:] - h[:-1])
    if len(sample.future):
        prev = np.vstack([h[-1:], sample.future[:-1]])
        y = frame.to_local(sample.future - prev).astype(np.float32)
    else:
        y = np.zeros((0, 2), np.float32)
    N = len(sample.neighbours)
    nd = np.zeros((N, T_p, 2), np.float32)
    nr = np.zeros((N, T_p, 2), np.float32)
    nv = np.zeros((N, T_p), bool)
    if N:
        nh = np.stack([n[1] for n in sample.neighbours])
        nv[:] = np.stack([n[2] for n in sample.neighbours]) != 0
        nr[:] = np.where(nv[..., None], frame.to_local(nh - h[None]), 0.0)
        both = nv[:, 1:] & nv[:, :-1]
        nd[:, 1:] = np.where(both[..., None], frame.to_local(nh[:, 1:] - nh[:, :-1]), 0.0)
    here = frame.origin
    starts, ends = [], []
    for _, pts in sample.lanes:
        for k in range(len(pts) - 1):
            s, e = pts[k], pts[k + 1]
            ds, de = s - here, e - here
            if math.sqrt(ds[0] ** 2 + ds[1] ** 2) <= lane_radius or \
                    math.sqrt(de[0] ** 2 + de[1] ** 2) <= lane_radius:
                starts.append(s)
                ends.append(e)
    if starts:
        starts, ends = np.array(starts), np.array(ends)
        lane_vec = frame.to_local(ends - starts).astype(np.float32)
        lane_rel = frame.to_local(starts - here).astype(np.float32)
    else:
        lane_vec = lane_rel = np.zeros((0, 2), np.float32)
    return {"x": x, "y": y, "nbr_disp": nd, "nbr_rel": nr, "nbr_valid": nv,
            "lane_vec": lane_vec, "lane_rel": lane_rel}


def collate(inputs, data_scale, device="cpu"):
    """Pads B model inputs into the encoder's batch, dividing by data_scale in double then
    rounding to float (as the C++ `scaled`). y (model units) is included when every input has it."""
    B = len(inputs)
    T_p = inputs[0]["x"].shape[0]
    N = max(i["nbr_valid"].shape[0] for i in inputs)
    L = max(i["lane_vec"].shape[0] for i in inputs)

    def scale(a):
        return (a.astype(np.float64) / data_scale).astype(np.float32)

    out = {"x": np.stack([scale(i["x"]) for i in inputs]),
           "nbr_disp": np.zeros((B, N, T_p, 2), np.float32),
           "nbr_rel": np.zeros((B, N, T_p, 2), np.float32),
           "nbr_valid": np.zeros((B, N, T_p), bool),
           "lane_vec": np.zeros((B, L, 2), np.float32),
           "lane_rel": np.zeros((B, L, 2), np.float32),
           "lane_valid": np.zeros((B, L), bool)}
    for b, i in enumerate(inputs):
        n, l = i["nbr_valid"].shape[0], i["lane_vec"].shape[0]
        out["nbr_disp"][b, :n] = scale(i["nbr_disp"])
        out["nbr_rel"][b, :n] = scale(i["nbr_rel"])
        out["nbr_valid"][b, :n] = i["nbr_valid"]
        out["lane_vec"][b, :l] = scale(i["lane_vec"])
        out["lane_rel"][b, :l] = scale(i["lane_rel"])
        out["lane_valid"][b, :l] = True
    return {k: torch.from_numpy(v).to(device) for k, v in out.items()}
