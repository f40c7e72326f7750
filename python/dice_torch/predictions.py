"""Prediction sets (docs/predictions.md): any predictor's samples over a whole split, as
safetensors files that `dice eval --predictions` measures.

- `PredictionSetWriter`: appends windows one at a time (`add`, or `add_recording` with what a
  `recorder.TraceRecorder` recorded, states included) and writes the set on `close()` (or at
  the end of a `with` block) with the layout of dice's safetensors writer (compact JSON header,
  keys sorted, padded with spaces to 8 bytes, the tensors' data in name order) and its content
  hash, atomically (files.write_atomic). With `max_windows_per_file` the set is split into
  FILE with `.part-0000`, `.part-0001`, … before the extension, each written when it is full.
  Every input is checked as the C++ reader checks the file; a refusal is a `PredictionSetError`
  of one line naming the window and the field.
- `read_prediction_set(paths)`: a strict reader in numpy, refusing what the spec refuses
  (unknown metadata keys or tensors, dtypes, shapes against the metadata, non-finite values,
  masks, scene indices, a content hash that does not match), each with one line naming the file,
  the tensor or key and the first bad element. Several files read as one set.
- `prediction_set_hash(paths)`: the set's identity (docs/predictions.md, "Identity").
"""
import hashlib
import json
import math
import os
import re
import struct
import sys

import numpy as np

from . import files
from . import safetensors_io
from .recorder import TraceRecorder, double_text, trace_form

FORMAT = "dice-predictions"
VERSION = "1"
MAX_WINDOWS = 10_000_000
MAX_SAMPLES = 10_000
MAX_T = 1000
MAX_STEPS = 100_000
MAX_SCENES = 1_000_000
MAX_FRAME = 10 ** 12
MAX_FILE_BYTES = files.MAX_SAFETENSORS_BYTES
MAX_NEIGHBOURS = 100_000   # B, neighbour rows per window (the C++ reader's bound)
MAX_PARTS = 10_000   # .part-0000 … .part-9999: four digits keep the name order the set's order
SET_HASH_TAG = "dice-prediction-set-v1"
CONTENT_HASH_KEY = safetensors_io.CONTENT_HASH_KEY
STATES_FRAMES = ("world", "agent")
STATES_KINDS = ("positions", "displacements", "velocities")

# dtype name: (numpy dtype, bytes per value); BF16 has no numpy dtype (read as uint16 bits).
DTYPES = {"F32": (np.dtype("<f4"), 4), "F16": (np.dtype("<f2"), 2), "BF16": (None, 2),
          "I32": (np.dtype("<i4"), 4), "I64": (np.dtype("<i8"), 8), "U8": (np.dtype("u1"), 1)}
_DTYPES_TEXT = "F32, F16, BF16, I32, I64 or U8"
_FLOAT = ("F32", "F16", "BF16")
_INT = ("I32", "I64")
_MASK = ("U8",)

# name: (allowed dtypes, dims (letters are sizes of the metadata, B the neighbours'), what one
# value is in messages)
TENSORS = {
    "samples": (_FLOAT, ("N", "M", "T_f", 2), "position"),
    "history": (_FLOAT, ("N", "T_p", 2), "position"),
    "scene": (_INT, ("N",), "scene index"),
    "agent": (_INT, ("N",), "agent id"),
    "frame": (_INT, ("N",), "frame"),
    "scores": (_FLOAT, ("N", "M"), "score"),
    "future": (_FLOAT, ("N", "T_f", 2), "position"),
    "states": (_FLOAT, ("N", "S", "M", "T_f", 2), "state"),
    "neighbours": (_FLOAT, ("N", "B", "T_p", 2), "position"),
    "neighbour_valid": (_MASK, ("N", "B", "T_p"), "mask value"),
    "neighbour_id": (_INT, ("N", "B"), "neighbour id"),
}
REQUIRED_TENSORS = ("samples", "history", "scene", "agent", "frame")
OPTIONAL_TENSORS = ("scores", "future", "states", "neighbours")   # neighbours: with its two

METADATA_KEYS = ("format", "version", "windows", "samples", "history_steps", "future_steps",
                 "dt", "scenes", "model", "source", "steps", "states_frame", "states_kind",
                 "states_scale", "step_labels", CONTENT_HASH_KEY)
REQUIRED_KEYS = ("format", "version", "windows", "samples", "history_steps", "future_steps",
                 "dt", "scenes")


class PredictionSetError(ValueError):
    """A prediction set that cannot be written or read: one line naming the file (reading) or
    the window (writing) and the field."""


# ---------------------------------------------------------------- shared helpers

def _index_text(index):
    return "".join(f"[{int(i)}]" for i in index)


def _shape_text(shape):
    return "[" + ", ".join(str(int(d)) for d in shape) + "]"


def _first_bad_float(values):
    """(index tuple, "NaN" | "inf" | "-inf") of the first non-finite value, or None."""
    finite = np.isfinite(values)
    if finite.all():
        return None
    index = tuple(int(i) for i in np.argwhere(~finite)[0])
    v = values[index]
    return index, "NaN" if np.isnan(v) else ("inf" if v > 0 else "-inf")


def set_identity(file_hashes):
    """The set's identity from its files' content hashes (64 hex digits each), in order."""
    h = hashlib.sha256(SET_HASH_TAG.encode() + b"\0")
    for digest in file_hashes:
        h.update(digest.encode("ascii") + b"\0")
    return h.hexdigest()


def part_path(path, index):
    """FILE with `.part-NNNN` inserted before its extension: out/set.safetensors →
    out/set.part-0000.safetensors (a name without an extension gets it at the end)."""
    folder, name = os.path.split(os.fspath(path))
    stem, ext = os.path.splitext(name)
    return os.path.join(folder, f"{stem}.part-{index:04d}{ext}")


def set_files(path_or_paths):
    """The files of a set, in the set's order, as `dice eval --predictions` finds them: a
    comma-separated list of files (`a.safetensors,b.safetensors`), a directory (its
    `*.safetensors` files in byte order of their names) or one file; from Python also a list
    of paths (a directory among them stands for its files; a path with a comma in it can only
    be given this way)."""
    if isinstance(path_or_paths, (list, tuple)):
        items = [os.fspath(p) for p in path_or_paths]
    else:
        text = os.fspath(path_or_paths)
        items = text.split(",") if "," in text else [text]
        if "" in items:
            raise PredictionSetError(f"an empty file name in the list {text!r}")
    if not items:
        raise PredictionSetError("a prediction set needs at least one file")
    out = []
    for item in items:
        if os.path.isdir(item):
            names = sorted((n for n in os.listdir(item)
                            if n.endswith(".safetensors") and n != ".safetensors"),
                           key=os.fsencode)
            if not names:
                raise PredictionSetError(f"{item}: the directory holds no *.safetensors file")
            out.extend(os.path.join(item, n) for n in names)
        else:
            out.append(item)
    return out


def _read_bytes(path):
    try:
        return files.read_regular(path, MAX_FILE_BYTES)
    except files.FileError as e:
        raise PredictionSetError(str(e)) from None


def _layout(data, path):
    """safetensors_io.parse_layout with the prediction set's dtypes."""
    try:
        return safetensors_io.parse_layout(data, path, DTYPES, _DTYPES_TEXT)
    except safetensors_io.SafetensorsError as e:
        raise PredictionSetError(str(e)) from None


def _verified_hash(path, metadata, entries, buffer):
    """(the file's content hash, whether the file carried it): a stored hash is checked
    against the contents, an absent one computed."""
    stored = metadata.get(CONTENT_HASH_KEY)
    others = {k: v for k, v in metadata.items() if k != CONTENT_HASH_KEY}
    actual = safetensors_io.content_hash(others, [(e[0], e[1], e[2]) for e in entries], buffer)
    if stored is None:
        return actual, False
    if stored != actual:
        raise PredictionSetError(
            f"{path}: content hash mismatch ({CONTENT_HASH_KEY} {stored[:16]}…, contents hash "
            f"to {actual[:16]}…): the file changed after it was written (a bit flip, a "
            "truncated copy or an edit); restore it, or write the set again")
    return actual, True


def file_hash(path):
    """The content hash of one file of a set (docs/limits.md, "Content hash"): its
    dice_sha256, checked against the contents, or computed when it carries none."""
    data = _read_bytes(path)
    metadata, entries, buffer = _layout(data, path)
    return _verified_hash(path, metadata, entries, buffer)[0]


def prediction_set_hash(path_or_paths):
    """The set identity of docs/predictions.md ("Identity"): SHA-256 (64 lowercase hex digits)
    of `dice-prediction-set-v1` NUL, then each file's content hash and NUL, files in order."""
    return set_identity([file_hash(p) for p in set_files(path_or_paths)])


# ---------------------------------------------------------------- reading

_DECIMAL_INT = re.compile(r"[0-9]{1,20}")
_DECIMAL_REAL = re.compile(r"[+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?")


def _snippet(text, limit=40):
    return json.dumps(text if len(text) <= limit else text[:limit] + "…", ensure_ascii=False)


def _meta_int(path, meta, key, lo, hi):
    text = meta[key]
    if not _DECIMAL_INT.fullmatch(text) or not lo <= int(text) <= hi:
        raise PredictionSetError(f"{path}: metadata {key}: expected a decimal integer in "
                                 f"[{lo}, {hi}], found {_snippet(text)}")
    return int(text)


def _meta_real(path, meta, key, lo, hi, range_text):
    text = meta[key]
    value = float(text) if _DECIMAL_REAL.fullmatch(text) else math.nan
    if not (math.isfinite(value) and lo <= value <= hi):
        raise PredictionSetError(f"{path}: metadata {key}: expected a decimal number in "
                                 f"{range_text}, found {_snippet(text)}")
    return value


def _meta_strings(path, meta, key, least, most, exact=None):
    """A metadata value holding a strict JSON array of strings."""
    def constant(name):
        raise ValueError(f"{name} is not JSON")

    what = f"exactly {exact}" if exact is not None else f"{least} to {most}"
    try:
        value = json.loads(meta[key], parse_constant=constant)
    except (ValueError, RecursionError):
        value = None
    if not isinstance(value, list) or not all(isinstance(s, str) for s in value):
        raise PredictionSetError(f"{path}: metadata {key}: expected a JSON array of {what} "
                                 f"strings, found {_snippet(meta[key])}")
    if (exact is not None and len(value) != exact) or not least <= len(value) <= most:
        raise PredictionSetError(f"{path}: metadata {key}: expected a JSON array of {what} "
                                 f"strings, found {len(value)}")
    return value


def _read_metadata(path, meta):
    """The checked metadata of one file as a dict of parsed values."""
    if "format" not in meta:
        raise PredictionSetError(f"{path}: metadata format is missing; a prediction set has "
                                 f'format "{FORMAT}" (docs/predictions.md)')
    if meta["format"] != FORMAT:
        raise PredictionSetError(f"{path}: metadata format: expected \"{FORMAT}\", found "
                                 f"{_snippet(meta['format'])}; is this a prediction set?")
    for key in meta:
        if key not in METADATA_KEYS:
            raise PredictionSetError(f"{path}: metadata key {_snippet(key)} is not one a "
                                     f"prediction set has ({', '.join(METADATA_KEYS)}); a "
                                     "misspelt key is never ignored")
    for key in REQUIRED_KEYS:
        if key not in meta:
            raise PredictionSetError(f"{path}: metadata {key} is missing (required: "
                                     f"{', '.join(REQUIRED_KEYS)})")
    if meta["version"] != VERSION:
        raise PredictionSetError(f"{path}: metadata version: this reader reads version "
                                 f"{VERSION}, found {_snippet(meta['version'])}")
    out = {
        "windows": _meta_int(path, meta, "windows", 1, MAX_WINDOWS),
        "samples": _meta_int(path, meta, "samples", 1, MAX_SAMPLES),
        "history_steps": _meta_int(path, meta, "history_steps", 1, MAX_T),
        "future_steps": _meta_int(path, meta, "future_steps", 1, MAX_T),
        "dt": _meta_real(path, meta, "dt", 1e-9, 1e9, "[1e-9, 1e9]"),
        "scenes": _meta_strings(path, meta, "scenes", 1, MAX_SCENES),
        "model": meta.get("model"),
        "source": meta.get("source"),
        "steps": None,
        "states_frame": "world",
        "states_kind": "positions",
        "states_scale": 1.0,
        "step_labels": None,
    }
    if "steps" in meta:
        out["steps"] = _meta_int(path, meta, "steps", 1, MAX_STEPS)
    else:
        for key in ("states_frame", "states_kind", "states_scale", "step_labels"):
            if key in meta:
                raise PredictionSetError(f"{path}: metadata {key} describes per-step states, "
                                         "but there is no steps key (and so no states)")
    if "states_frame" in meta:
        if meta["states_frame"] not in STATES_FRAMES:
            raise PredictionSetError(f"{path}: metadata states_frame: expected world or agent, "
                                     f"found {_snippet(meta['states_frame'])}")
        out["states_frame"] = meta["states_frame"]
    if "states_kind" in meta:
        if meta["states_kind"] not in STATES_KINDS:
            raise PredictionSetError(f"{path}: metadata states_kind: expected positions, "
                                     "displacements or velocities, found "
                                     f"{_snippet(meta['states_kind'])}")
        out["states_kind"] = meta["states_kind"]
    if "states_scale" in meta:
        out["states_scale"] = _meta_real(path, meta, "states_scale", 1e-9, 1e9,
                                         "[1e-9, 1e9] (units per metre)")
    if "step_labels" in meta:
        out["step_labels"] = _meta_strings(path, meta, "step_labels", 0, MAX_STEPS,
                                           exact=out["steps"])
    return out


def _or_list(items):
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " or " + items[-1]


_SIZE_KEYS = {"N": "windows", "M": "samples", "T_p": "history_steps", "T_f": "future_steps",
              "S": "steps"}


def _check_table(path, info, entries):
    """Every tensor known, present as required, of an allowed dtype and of the shape the
    metadata declares (before any value is read)."""
    table = {}
    for name, dtype, shape, begin, end in entries:
        if name not in TENSORS:
            raise PredictionSetError(f"{path}: tensor '{name}' is not one a prediction set has "
                                     f"({', '.join(TENSORS)}); an unknown tensor is never "
                                     "ignored")
        table[name] = (dtype, shape, begin, end)
    for name in REQUIRED_TENSORS:
        if name not in table:
            raise PredictionSetError(f"{path}: tensor '{name}' is missing (required: "
                                     f"{', '.join(REQUIRED_TENSORS)})")
    if info["steps"] is not None and "states" not in table:
        raise PredictionSetError(f"{path}: metadata steps = {info['steps']} but there is no "
                                 "tensor 'states'")
    if "states" in table and info["steps"] is None:
        raise PredictionSetError(f"{path}: tensor 'states' needs the metadata key steps (S, "
                                 "the states per sample)")
    trio = [n for n in ("neighbours", "neighbour_valid", "neighbour_id") if n in table]
    if trio and len(trio) != 3:
        missing = [n for n in ("neighbours", "neighbour_valid", "neighbour_id")
                   if n not in table]
        raise PredictionSetError(f"{path}: tensor '{trio[0]}' needs tensor '{missing[0]}' "
                                 "(neighbours, neighbour_valid and neighbour_id go together)")
    sizes = {"N": info["windows"], "M": info["samples"], "T_p": info["history_steps"],
             "T_f": info["future_steps"], "S": info["steps"]}
    if trio:
        shape = table["neighbours"][1]
        sizes["B"] = shape[1] if len(shape) == 4 else -1
        if sizes["B"] > MAX_NEIGHBOURS:
            raise PredictionSetError(f"{path}: tensor 'neighbours': {sizes['B']} neighbour rows "
                                     f"per window, more than {MAX_NEIGHBOURS}")
    for name in [n for n in TENSORS if n in table]:
        dtype, shape = table[name][:2]
        allowed, dims, _ = TENSORS[name]
        if dtype not in allowed:
            raise PredictionSetError(f"{path}: tensor '{name}': dtype {dtype} is not allowed "
                                     f"(expected {_or_list(allowed)})")
        expected = [d if isinstance(d, int) else sizes[d] for d in dims]
        if list(shape) != expected:
            letters = "[" + ", ".join(str(d) for d in dims) + "]"
            if "B" in dims and len(shape) != len(dims):
                raise PredictionSetError(f"{path}: tensor '{name}': shape {_shape_text(shape)} "
                                         f"does not have the form {letters}")
            declared = ", ".join(f"{_SIZE_KEYS[d]} = {sizes[d]}" for d in dims
                                 if isinstance(d, str) and d != "B")
            raise PredictionSetError(
                f"{path}: tensor '{name}': shape {_shape_text(shape)} does not match the "
                f"metadata ({declared}: expected {letters} = {_shape_text(expected)})")
    return table


def _values(path, name, dtype, shape, raw):
    """A tensor's values (float32, int64 or uint8) with the spec's per-value checks."""
    if dtype == "BF16":
        values = (np.frombuffer(raw, dtype="<u2").astype(np.uint32) << 16).view(np.float32)
    else:
        values = np.frombuffer(raw, dtype=DTYPES[dtype][0])
    values = values.reshape(shape)
    if dtype in _FLOAT:
        values = values.astype(np.float32)
        bad = _first_bad_float(values)
        if bad is not None:
            raise PredictionSetError(f"{path}: {name}{_index_text(bad[0])}: {bad[1]}; every "
                                     f"{TENSORS[name][2]} must be finite")
        return values
    if dtype in _INT:
        return values.astype(np.int64)
    values = values.astype(np.uint8)
    bad = np.argwhere(values > 1)
    if bad.size:
        index = tuple(bad[0])
        raise PredictionSetError(f"{path}: {name}{_index_text(index)}: {int(values[index])}; "
                                 "every mask value must be 0 or 1")
    return values


def _read_file(path):
    data = _read_bytes(path)
    metadata, entries, buffer = _layout(data, path)
    info = _read_metadata(path, metadata)
    table = _check_table(path, info, entries)
    if CONTENT_HASH_KEY in metadata and \
            not re.fullmatch(r"[0-9a-f]{64}", metadata[CONTENT_HASH_KEY]):
        raise PredictionSetError(f"{path}: metadata {CONTENT_HASH_KEY}: expected 64 lowercase "
                                 f"hex digits, found {_snippet(metadata[CONTENT_HASH_KEY])}")
    digest, verified = _verified_hash(path, metadata, entries, buffer)
    if not verified and path not in _noted:
        _noted.add(path)
        print(f"note: {path}: has no content hash (written by another tool); loaded "
              "unverified", file=sys.stderr)
    arrays = {}
    for name, (dtype, shape, begin, end) in table.items():
        arrays[name] = _values(path, name, dtype, shape, bytes(buffer[begin:end]))
    scenes = info["scenes"]
    bad = np.flatnonzero((arrays["scene"] < 0) | (arrays["scene"] >= len(scenes)))
    if bad.size:
        raise PredictionSetError(f"{path}: scene[{bad[0]}]: {arrays['scene'][bad[0]]} is not an "
                                 f"index into scenes (it names {len(scenes)}: 0 … "
                                 f"{len(scenes) - 1})")
    bad = np.flatnonzero(np.abs(arrays["frame"]) > MAX_FRAME)
    if bad.size:
        raise PredictionSetError(f"{path}: frame[{bad[0]}]: {arrays['frame'][bad[0]]}; every "
                                 "frame must be within ±10^12")
    metadata = {k: v for k, v in metadata.items() if k != CONTENT_HASH_KEY}
    return {"path": path, "info": info, "arrays": arrays, "hash": digest,
            "hash_verified": verified, "metadata": metadata}


_noted = set()


class PredictionSet:
    """A prediction set as read: arrays of every window of every file, in the set's order.

    Sizes: `windows` (N), `M`, `T_p`, `T_f`, `S` (None without states), `dt`. Arrays (numpy):
    `samples` [N, M, T_f, 2] float32, `history` [N, T_p, 2], `scene` [N] int64 (an index into
    `scenes`, the distinct names of all files in first-seen order; `scene_names` gives each
    window's), `agent`, `frame` [N] int64; `scores` [N, M], `future` [N, T_f, 2], `states`
    [N, S, M, T_f, 2], `neighbours` [N, B, T_p, 2], `neighbour_valid` [N, B, T_p] uint8,
    `neighbour_id` [N, B] int64, each None where the set has none (files with fewer neighbour
    rows are padded: positions 0, valid 0, id 0). Metadata: `model`, `source`,
    `states_frame`, `states_kind`, `states_scale`, `step_labels`; `paths`, `file_hashes`,
    `hash_verified` per file, `metadata` (each file's, without dice_sha256) and `sha256`, the
    set's identity. `set[name]` is `getattr(set, name)`."""

    def __getitem__(self, name):
        return getattr(self, name)

    def window_neighbours(self, i):
        """Window i's neighbours as [(id, history [T_p, 2], valid [T_p])], padding rows (all
        valid 0) left out; [] where the set has no neighbours."""
        if self.neighbours is None:
            return []
        return [(int(self.neighbour_id[i, b]), self.neighbours[i, b], self.neighbour_valid[i, b])
                for b in range(self.neighbours.shape[1]) if self.neighbour_valid[i, b].any()]

    def __repr__(self):
        return (f"PredictionSet({self.windows} windows, M = {self.M}, T_p = {self.T_p}, "
                f"T_f = {self.T_f}, {len(self.paths)} file(s), sha256 {self.sha256[:16]}…)")


# Keys that must agree across the files of a set (docs/predictions.md lists the first six;
# the states' units too, as dice checks, or the set's states would mean different things).
# step_labels may differ: the set's are the first file's.
_AGREE = ("samples", "history_steps", "future_steps", "dt", "model", "steps", "states_frame",
          "states_kind", "states_scale")


def read_prediction_set(path_or_paths):
    """Reads a prediction set strictly (docs/predictions.md): one file, a list of files, a
    directory of them or a comma-separated list (`set_files`). Returns a `PredictionSet`;
    refusals are one-line `PredictionSetError`s naming the file."""
    paths = set_files(path_or_paths)
    parts = [_read_file(p) for p in paths]
    first = parts[0]
    for part in parts[1:]:
        for key in _AGREE:
            a, b = first["info"][key], part["info"][key]
            if a != b:
                raise PredictionSetError(f"{part['path']}: metadata {key} is "
                                         f"{json.dumps(b, ensure_ascii=False)}, but "
                                         f"{first['path']} has {json.dumps(a, ensure_ascii=False)}"
                                         "; every file of a set must agree")
        for name in OPTIONAL_TENSORS:
            here, there = name in part["arrays"], name in first["arrays"]
            if here != there:
                raise PredictionSetError(
                    f"{part['path']}: {'has' if here else 'has no'} tensor '{name}' but "
                    f"{first['path']} {'has none' if here else 'has one'}; every file of a set "
                    "must have the same optional tensors")
    total = sum(p["info"]["windows"] for p in parts)
    if total > MAX_WINDOWS:
        raise PredictionSetError(f"{paths[0]}: the set's {len(paths)} files hold {total} "
                                 f"windows, more than {MAX_WINDOWS}")
    s = PredictionSet()
    info = first["info"]
    s.paths = paths
    s.file_hashes = [p["hash"] for p in parts]
    s.hash_verified = [p["hash_verified"] for p in parts]
    s.metadata = [p["metadata"] for p in parts]
    s.sha256 = set_identity(s.file_hashes)
    s.windows = total
    s.M, s.T_p, s.T_f, s.S = info["samples"], info["history_steps"], info["future_steps"], \
        info["steps"]
    s.dt = info["dt"]
    for key in ("model", "source", "states_frame", "states_kind", "states_scale",
                "step_labels"):
        setattr(s, key, info[key])
    # scene names: the distinct names over the files, first seen first
    s.scenes, where = [], {}
    scene_index = []
    for p in parts:
        names = p["info"]["scenes"]
        s_index = np.array([where.setdefault(n, len(where)) for n in names], np.int64)
        scene_index.append(s_index[p["arrays"]["scene"]])
    s.scenes = list(where)
    s.scene = np.concatenate(scene_index)
    s.scene_names = [s.scenes[i] for i in s.scene.tolist()]

    def joined(name):
        if name not in first["arrays"]:
            return None
        return np.concatenate([p["arrays"][name] for p in parts])

    for name in ("samples", "history", "agent", "frame", "scores", "future", "states"):
        setattr(s, name, joined(name))
    s.neighbours = s.neighbour_valid = s.neighbour_id = None
    if "neighbours" in first["arrays"]:
        B = max(p["arrays"]["neighbours"].shape[1] for p in parts)
        n_list, v_list, i_list = [], [], []
        for p in parts:
            a = p["arrays"]
            n, b = a["neighbours"].shape[:2]
            n_list.append(np.concatenate(
                [a["neighbours"], np.zeros((n, B - b, s.T_p, 2), np.float32)], axis=1))
            v_list.append(np.concatenate(
                [a["neighbour_valid"], np.zeros((n, B - b, s.T_p), np.uint8)], axis=1))
            i_list.append(np.concatenate(
                [a["neighbour_id"], np.zeros((n, B - b), np.int64)], axis=1))
        s.neighbours = np.concatenate(n_list)
        s.neighbour_valid = np.concatenate(v_list)
        s.neighbour_id = np.concatenate(i_list)
    return s


# ---------------------------------------------------------------- writing

def serialize(tensors, metadata):
    """The bytes of one file, with the layout of dice's safetensors writer (safetensors_io.
    serialize) for any of the set's dtypes: the tensors (numpy arrays of <f4, <i4, <i8 or u1)
    in name order, a compact JSON header with sorted keys padded with spaces to 8 bytes, and the
    content hash added to the metadata."""
    names = {np.dtype("<f4"): "F32", np.dtype("<i4"): "I32", np.dtype("<i8"): "I64",
             np.dtype("u1"): "U8"}
    metadata = dict(metadata)
    header, table, blobs, offset = {}, [], [], 0
    for name in sorted(tensors, key=lambda s: s.encode("utf-8")):
        array = np.ascontiguousarray(tensors[name])
        dtype = names[array.dtype]
        blob = array.tobytes()
        header[name] = {"data_offsets": [offset, offset + len(blob)], "dtype": dtype,
                        "shape": list(array.shape)}
        table.append((name, dtype, list(array.shape)))
        offset += len(blob)
        blobs.append(blob)
    data = b"".join(blobs)
    metadata[CONTENT_HASH_KEY] = safetensors_io.content_hash(metadata, table, data)
    header["__metadata__"] = {k: metadata[k] for k in sorted(metadata)}
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    text = text.encode("utf-8")
    text += b" " * ((8 - len(text) % 8) % 8)
    return struct.pack("<Q", len(text)) + text + data


def _as_numbers(x, what):
    """x (numpy, nested lists, a torch tensor of any dtype) as a float64 array."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # torch (bf16 has no numpy dtype)
        x = x.detach().cpu()
        if x.is_complex():
            raise PredictionSetError(f"{what}: expected real numbers, got a complex tensor")
        x = x.double().numpy()
    try:
        a = np.asarray(x)
    except (ValueError, TypeError):
        raise PredictionSetError(f"{what}: expected an array of numbers (nested lists of one "
                                 "shape)") from None
    if a.dtype.kind not in "fiub":
        raise PredictionSetError(f"{what}: expected numbers, got an array of {a.dtype}")
    return a.astype(np.float64)


def _float_array(x, what, shape, letters, noun="position"):
    a = _as_numbers(x, what)
    if a.shape != tuple(shape):
        raise PredictionSetError(f"{what}: expected shape {letters} = {_shape_text(shape)}, got "
                                 f"{_shape_text(a.shape)}")
    with np.errstate(over="ignore", invalid="ignore"):
        f = a.astype("<f4")
    bad = _first_bad_float(f)
    if bad is not None:
        shown = float(a[bad[0]])
        value = bad[1] if not math.isfinite(shown) else f"{shown!r} (past float32)"
        raise PredictionSetError(f"{what}{_index_text(bad[0])}: {value}; every {noun} must be "
                                 "finite")
    return f


def _integer(v, what, lo, hi, range_text):
    if isinstance(v, np.ndarray) and v.ndim == 0:
        v = v.item()  # a 0-d array
    elif hasattr(v, "dim") and hasattr(v, "item") and v.dim() == 0:
        v = v.item()  # a 0-d torch tensor
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise PredictionSetError(f"{what}: expected an integer {range_text}, got {v!r}")
    v = int(v)
    if not lo <= v <= hi:
        raise PredictionSetError(f"{what}: expected an integer {range_text}, got {v}")
    return v


def _real(v, what, lo, hi, range_text):
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                              np.floating)):
        raise PredictionSetError(f"{what}: expected a number {range_text}, got {v!r}")
    v = float(v)
    if not (lo <= v <= hi):
        raise PredictionSetError(f"{what}: expected a number {range_text}, got {v!r}")
    return v


def _text(v, what):
    if not isinstance(v, str):
        raise PredictionSetError(f"{what}: expected a string, got {v!r}")
    try:
        v.encode("utf-8")
    except UnicodeEncodeError:
        raise PredictionSetError(f"{what}: holds a character that is not UTF-8 ({v!r})") \
            from None
    return v


_INT64 = (-(1 << 63), (1 << 63) - 1)


def _close(a, b):
    return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=0.0)


class PredictionSetWriter:
    """Writes a prediction set (docs/predictions.md) window by window.

        with PredictionSetWriter("out/set.safetensors", samples=20, history_steps=8,
                                 future_steps=12, dt=0.4, model="my-model") as w:
            for window in windows:
                w.add(history, samples, scene, agent, frame, scores=scores, future=future)

    path: the file (with max_windows_per_file: FILE.part-0000.EXT, … of N windows each, each
    written as soon as it is full). samples (M), history_steps (T_p), future_steps (T_f), dt
    (seconds per step): the set's sizes; model, source: free text; steps (S): per-step states
    per sample, then required in every window, in the units states_frame ("world" or "agent"),
    states_kind ("positions", "displacements", "velocities") and states_scale (units per
    metre) declare; step_labels: S strings. Arrays are numpy, nested lists or torch tensors of
    any dtype; positions are world metres; everything is stored as float32 and checked before it
    is stored, each refusal a one-line PredictionSetError naming the window and the field.
    """

    def __init__(self, path, samples, history_steps, future_steps, dt, model=None, source=None,
                 steps=None, states_frame="world", states_kind="positions", states_scale=1.0,
                 step_labels=None, max_windows_per_file=None):
        who = "PredictionSetWriter"
        if not isinstance(path, (str, os.PathLike)) or not os.fspath(path):
            raise PredictionSetError(f"{who}: path: expected a file name, got {path!r}")
        self.path = os.fspath(path)
        self.M = _integer(samples, f"{who}: samples", 1, MAX_SAMPLES, f"in [1, {MAX_SAMPLES}]")
        self.T_p = _integer(history_steps, f"{who}: history_steps", 1, MAX_T, f"in [1, {MAX_T}]")
        self.T_f = _integer(future_steps, f"{who}: future_steps", 1, MAX_T, f"in [1, {MAX_T}]")
        self.dt = _real(dt, f"{who}: dt", 1e-9, 1e9, "in [1e-9, 1e9] (seconds per step)")
        self.model = None if model is None else _text(model, f"{who}: model")
        self.source = None if source is None else _text(source, f"{who}: source")
        self.S = None if steps is None else _integer(steps, f"{who}: steps", 1, MAX_STEPS,
                                                     f"in [1, {MAX_STEPS}]")
        if states_frame not in STATES_FRAMES:
            raise PredictionSetError(f"{who}: states_frame: expected world or agent, got "
                                     f"{states_frame!r}")
        if states_kind not in STATES_KINDS:
            raise PredictionSetError(f"{who}: states_kind: expected positions, displacements "
                                     f"or velocities, got {states_kind!r}")
        self.states_frame, self.states_kind = states_frame, states_kind
        self.states_scale = _real(states_scale, f"{who}: states_scale", 1e-9, 1e9,
                                  "in [1e-9, 1e9] (units per metre)")
        if steps is None and ((states_frame, states_kind, self.states_scale) !=
                              ("world", "positions", 1.0) or step_labels is not None):
            raise PredictionSetError(f"{who}: states_frame, states_kind, states_scale and "
                                     "step_labels describe per-step states: pass steps (S) too")
        self.step_labels = None
        if step_labels is not None:
            labels = list(step_labels) if isinstance(step_labels, (list, tuple)) else None
            if labels is None or len(labels) != self.S:
                raise PredictionSetError(f"{who}: step_labels: expected a list of steps = "
                                         f"{self.S} strings, got {step_labels!r:.60}")
            self.step_labels = [_text(t, f"{who}: step_labels[{i}]")
                                for i, t in enumerate(labels)]
        self.per_file = None
        if max_windows_per_file is not None:
            self.per_file = _integer(max_windows_per_file, f"{who}: max_windows_per_file", 1,
                                     MAX_WINDOWS, f"in [1, {MAX_WINDOWS}]")
        self._pending = []
        self._count = 0
        self._fields = None       # which optional fields the windows have (the first decides)
        self._first_with = {}
        self.paths = []           # the files written so far
        self.closed = False

    # ---------------------------------------------------------- adding windows

    def add(self, history, samples, scene, agent, frame, scores=None, future=None, states=None,
            neighbours=None):
        """One window: history [T_p, 2] and samples [M, T_f, 2] (world metres), scene (its
        name), agent (id) and frame (the current frame, within ±10^12); optionally scores [M]
        (higher = better), future [T_f, 2] (world metres), states [S, M, T_f, 2] (required
        exactly when the set has steps) and neighbours [(id, history [T_p, 2], valid [T_p] of
        0/1)] (or dicts with those keys)."""
        self._add("PredictionSetWriter.add", history, samples, scene, agent, frame, scores,
                  future, states, neighbours)

    def _add(self, who, history, samples, scene, agent, frame, scores, future, states,
             neighbours):
        if self.closed:
            raise PredictionSetError(f"{who}: the writer is closed")
        i = self._count
        where = f"{who}: window {i}"
        M, T_p, T_f, S = self.M, self.T_p, self.T_f, self.S
        window = {
            "history": _float_array(history, f"{where}: history", (T_p, 2), "[T_p, 2]"),
            "samples": _float_array(samples, f"{where}: samples", (M, T_f, 2), "[M, T_f, 2]"),
            "scene": _text(scene, f"{where}: scene"),
            "agent": _integer(agent, f"{where}: agent", *_INT64, "(64-bit)"),
            "frame": _integer(frame, f"{where}: frame", -MAX_FRAME, MAX_FRAME,
                              "within ±10^12"),
        }
        if scores is not None:
            window["scores"] = _float_array(scores, f"{where}: scores", (M,), "[M]", "score")
        if future is not None:
            window["future"] = _float_array(future, f"{where}: future", (T_f, 2), "[T_f, 2]")
        if S is None and states is not None:
            raise PredictionSetError(f"{where}: states: given, but the set has no steps; pass "
                                     "steps (S) to PredictionSetWriter to store states")
        if S is not None:
            if states is None:
                raise PredictionSetError(f"{where}: states: required, the set has steps = {S}")
            window["states"] = _float_array(states, f"{where}: states", (S, M, T_f, 2),
                                            "[S, M, T_f, 2]", "state")
        if neighbours is not None:
            window["neighbours"] = self._neighbours(neighbours, f"{where}: neighbours")
        fields = {name: name in window for name in OPTIONAL_TENSORS if name != "states"}
        if self._fields is None:
            self._fields = fields
        else:
            for name, here in fields.items():
                if here != self._fields[name]:
                    raise PredictionSetError(
                        f"{where}: {name}: {'given' if here else 'missing'}, but window 0 "
                        f"{'had none' if here else 'had them'}; whether a window has {name} "
                        "must be the same in every window of a set")
        self._pending.append(window)
        self._count += 1
        if self.per_file is not None and len(self._pending) == self.per_file:
            self._flush()

    def _neighbours(self, neighbours, what):
        if not isinstance(neighbours, (list, tuple)):
            raise PredictionSetError(f"{what}: expected a list of (id, history [T_p, 2], valid "
                                     f"[T_p]), got {type(neighbours).__name__}")
        if len(neighbours) > MAX_NEIGHBOURS:
            raise PredictionSetError(f"{what}: {len(neighbours)} neighbours, more than "
                                     f"{MAX_NEIGHBOURS}")
        out = []
        for b, n in enumerate(neighbours):
            w = f"{what}[{b}]"
            if isinstance(n, dict):
                n = (n.get("id"), n.get("history"), n.get("valid"))
            if not isinstance(n, (tuple, list)) or len(n) != 3:
                raise PredictionSetError(f"{w}: expected (id, history [T_p, 2], valid [T_p])")
            nid = _integer(n[0], f"{w} id", *_INT64, "(64-bit)")
            nh = _float_array(n[1], f"{w} history", (self.T_p, 2), "[T_p, 2]")
            valid = _as_numbers(n[2], f"{w} valid")
            if valid.shape != (self.T_p,):
                raise PredictionSetError(f"{w} valid: expected shape [T_p] = [{self.T_p}], got "
                                         f"{_shape_text(valid.shape)}")
            bad = np.flatnonzero((valid != 0) & (valid != 1))
            if bad.size:
                raise PredictionSetError(f"{w} valid[{bad[0]}]: {valid[bad[0]]:g}; every mask "
                                         "value must be 0 or 1")
            out.append((nid, nh, valid.astype(np.uint8)))
        return out

    def add_recording(self, recording, scene=None, agent=None, frame=None):
        """One window from a recording: a finished `recorder.TraceRecorder`, or a trace document
        (`recorder.read_trace`, `TraceRecorder.to_json()`, dice's own form too). Its history,
        future, neighbours, final samples in world metres and scores are stored; its steps'
        `y` become the window's states when the set has steps (the recording's states frame,
        kind and scale must be the set's; dice's own form is agent-frame displacements at
        scale 1/data_scale), and are left out when it has none. scene, agent and frame
        default to the recording's."""
        who = "PredictionSetWriter.add_recording"
        where = f"{who}: window {self._count}"
        if isinstance(recording, TraceRecorder):
            r = recording
            if r.samples is None:
                raise PredictionSetError(f"{where}: the recorder has not finished; call "
                                         "finish(samples) first")
            history, dt, future, samples, scores = r.history, r.dt, r.future, r.world, r.scores
            neighbours = r.neighbours
            ys = [st["y"] for st in r.steps]
            units = (r.states_frame, r.states_kind, r.scale)
            own = (r.scene, r.agent, r.frame)
        elif isinstance(recording, dict):
            try:
                sample = recording["sample"]
                history, dt = sample["history"], sample["dt"]
                future = sample.get("future") or None
                neighbours = sample.get("neighbours")
                if neighbours is not None:
                    neighbours = [(n["id"], n["history"], n["valid"]) for n in neighbours]
                samples = recording["samples"]["world"]
                scores = recording.get("scores")
                ys = [st["y"] for st in recording.get("steps") or []]
                if trace_form(recording) == "dice":
                    units = ("agent", "displacements",
                             1.0 / float(recording["model"]["config"]["data_scale"]))
                else:
                    st = recording.get("states") or {}
                    units = (st.get("frame", "world"), st.get("kind", "positions"),
                             st.get("scale", 1.0))
                own = (sample.get("scene", ""), sample.get("agent", 0), sample.get("frame", 0))
            except (KeyError, TypeError, AttributeError) as e:
                raise PredictionSetError(f"{where}: the trace document lacks {e} (is it a dice "
                                         "trace?)") from None
        else:
            raise PredictionSetError(f"{where}: expected a finished TraceRecorder or a trace "
                                     f"document, got {type(recording).__name__}")
        if not _close(dt, self.dt):
            raise PredictionSetError(f"{where}: dt: the recording has {float(dt)!r} s per step, "
                                     f"the set {self.dt!r}")
        states = None
        if self.S is not None:
            if len(ys) != self.S:
                raise PredictionSetError(f"{where}: states: the recording has {len(ys)} steps, "
                                         f"the set's steps = {self.S}")
            mine = (self.states_frame, self.states_kind, self.states_scale)
            if units[:2] != mine[:2] or not _close(units[2], mine[2]):
                raise PredictionSetError(
                    f"{where}: states: the recording's are {units[0]} {units[1]} at scale "
                    f"{float(units[2])!r}, the set's {mine[0]} {mine[1]} at scale {mine[2]!r}; "
                    "pass the recording's to PredictionSetWriter (states_frame, states_kind, "
                    "states_scale)")
            states = [np.asarray(y, np.float64) for y in ys]
            shapes = {a.shape for a in states}
            if len(shapes) != 1:
                raise PredictionSetError(f"{where}: states: the recording's steps differ in "
                                         "shape")
            states = np.stack(states)
        scene = own[0] if scene is None else scene
        agent = own[1] if agent is None else agent
        frame = own[2] if frame is None else frame
        self._add(who, history, samples, scene, agent, frame, scores, future, states,
                  neighbours)

    # ---------------------------------------------------------- writing

    def _file_tensors(self, windows):
        names, where = [], {}
        for w in windows:
            if w["scene"] not in where:
                where[w["scene"]] = len(names)
                names.append(w["scene"])
        t = {"samples": np.stack([w["samples"] for w in windows]),
             "history": np.stack([w["history"] for w in windows]),
             "scene": np.array([where[w["scene"]] for w in windows], "<i4"),
             "agent": np.array([w["agent"] for w in windows], "<i8"),
             "frame": np.array([w["frame"] for w in windows], "<i8")}
        for name in ("scores", "future", "states"):
            if name in windows[0]:
                t[name] = np.stack([w[name] for w in windows])
        if "neighbours" in windows[0]:
            n = len(windows)
            B = max(len(w["neighbours"]) for w in windows)
            pos = np.zeros((n, B, self.T_p, 2), "<f4")
            valid = np.zeros((n, B, self.T_p), "u1")
            ids = np.zeros((n, B), "<i8")    # padding rows: valid all 0, id 0 (as dice writes)
            for i, w in enumerate(windows):
                for b, (nid, nh, v) in enumerate(w["neighbours"]):
                    pos[i, b], valid[i, b], ids[i, b] = nh, v, nid
            t["neighbours"], t["neighbour_valid"], t["neighbour_id"] = pos, valid, ids
        meta = {"format": FORMAT, "version": VERSION, "windows": str(len(windows)),
                "samples": str(self.M), "history_steps": str(self.T_p),
                "future_steps": str(self.T_f), "dt": double_text(self.dt),
                "scenes": json.dumps(names, ensure_ascii=False, separators=(",", ":"))}
        if self.model is not None:
            meta["model"] = self.model
        if self.source is not None:
            meta["source"] = self.source
        if self.S is not None:
            meta["steps"] = str(self.S)
            meta["states_frame"] = self.states_frame
            meta["states_kind"] = self.states_kind
            meta["states_scale"] = double_text(self.states_scale)
            if self.step_labels is not None:
                meta["step_labels"] = json.dumps(self.step_labels, ensure_ascii=False,
                                                 separators=(",", ":"))
        return t, meta

    def _flush(self):
        windows, self._pending = self._pending, []
        if self.per_file is None:
            path = self.path
        else:
            part = len(self.paths)
            if part >= MAX_PARTS:
                raise PredictionSetError(f"PredictionSetWriter: {self.path}: more than "
                                         f"{MAX_PARTS} parts (.part-0000 … .part-9999); pass a "
                                         "larger max_windows_per_file")
            path = part_path(self.path, part)
        if len(windows) > MAX_WINDOWS:
            raise PredictionSetError(f"PredictionSetWriter: {path}: {len(windows)} windows, more "
                                     f"than {MAX_WINDOWS} in one file; pass "
                                     "max_windows_per_file")
        tensors, meta = self._file_tensors(windows)
        size = sum(a.nbytes for a in tensors.values())
        if size > MAX_FILE_BYTES:
            raise PredictionSetError(f"PredictionSetWriter: {path}: the windows' data is {size} "
                                     f"bytes, more than a file's {MAX_FILE_BYTES} (4 GiB); pass "
                                     "max_windows_per_file to split the set")
        data = serialize(tensors, meta)
        if len(data) > MAX_FILE_BYTES:
            raise PredictionSetError(f"PredictionSetWriter: {path}: the file would be "
                                     f"{len(data)} bytes, more than {MAX_FILE_BYTES} (4 GiB); "
                                     "pass max_windows_per_file to split the set")
        try:
            files.write_atomic(path, data)
        except files.FileError as e:
            raise PredictionSetError(str(e)) from None
        self.paths.append(path)

    def close(self):
        """Writes what is not written yet and returns the paths of the set's files. A set needs
        at least one window. (An exception inside a `with` block writes nothing more; parts
        already full stay written.)"""
        if self.closed:
            return list(self.paths)
        if self._count == 0:
            self.closed = True
            raise PredictionSetError(f"PredictionSetWriter: {self.path}: no windows were added; "
                                     "a prediction set holds at least one")
        if self._pending:
            self._flush()
        self.closed = True
        return list(self.paths)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:  # an error inside the block: the windows not yet written are dropped
            self.closed = True
        return False

    @property
    def windows(self):
        """The windows added so far."""
        return self._count
