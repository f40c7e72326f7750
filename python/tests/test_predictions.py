"""Prediction sets (docs/predictions.md; CTest: python_predictions): the numpy-only writer
printed in the page, dice_torch.predictions' writer and strict reader, split files and the
set's identity, every refusal one line, and `dice eval --predictions` against numpy's
minADE/minFDE.

The page's python block is taken from the page itself and run as printed, so the page stays
true. The tests of `dice eval --predictions` are skipped, saying so, with a dice whose
`dice eval --help` does not mention --predictions (one built before prediction sets).
"""
import hashlib
import json
import os
import re
import struct
import subprocess

import numpy as np
import pytest

pytest.importorskip("torch")  # the dice_torch package imports it

from checks import SOURCE_DIR  # noqa: E402

from dice_torch import predictions, recorder, safetensors_io  # noqa: E402
from dice_torch.predictions import (PredictionSetError, PredictionSetWriter,  # noqa: E402
                                    prediction_set_hash, read_prediction_set)

PAGE = os.path.join(SOURCE_DIR, "docs", "predictions.md")
SECTION = "## Writing a set"


def doc_write_set():
    """write_set of docs/predictions.md ("With numpy alone"), run as printed."""
    with open(PAGE) as f:
        text = f.read()
    assert SECTION in text, f"docs/predictions.md has no section {SECTION!r}"
    section = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1, f"{SECTION!r}: expected 1 python block, found {len(blocks)}"
    namespace = {"__name__": "docs_predictions_md"}
    exec(compile(blocks[0], "docs/predictions.md", "exec"), namespace)
    return namespace["write_set"]


def random_windows(seed, N=7, M=20, T_p=8, T_f=12, scenes=("zeta", "alpha", "mid")):
    """N windows of walkers: history and future continue one random walk, the samples scatter
    around the future, scores are random; scene indices, agents and frames are distinct."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(0.4, 0.15, size=(N, T_p + T_f, 2))
    track = np.cumsum(steps, axis=1) + rng.uniform(-20, 20, size=(N, 1, 2))
    history, future = track[:, :T_p], track[:, T_p:]
    spread = np.linspace(0.05, 1.0, T_f)[None, None, :, None]
    samples = future[:, None] + rng.normal(size=(N, M, T_f, 2)) * spread * rng.uniform(
        0.2, 2.0, size=(N, M, 1, 1))
    return {"samples": samples.astype("<f4"), "history": history.astype("<f4"),
            "future": future.astype("<f4"), "scores": rng.normal(size=(N, M)).astype("<f4"),
            "scene": (np.arange(N) % len(scenes)).astype("<i4"),
            "agent": rng.permutation(1000)[:N].astype("<i8"),
            "frame": (np.arange(N) * 10 + 100).astype("<i8"), "scenes": list(scenes)}


def write_with_writer(path, w, dt=0.4, model="my-model", **kw):
    N, M, T_f, _ = w["samples"].shape
    with PredictionSetWriter(path, samples=M, history_steps=w["history"].shape[1],
                             future_steps=T_f, dt=dt, model=model, **kw) as writer:
        for i in range(N):
            writer.add(w["history"][i], w["samples"][i], w["scenes"][w["scene"][i]],
                       int(w["agent"][i]), int(w["frame"][i]),
                       scores=None if w.get("scores") is None else w["scores"][i],
                       future=None if w.get("future") is None else w["future"][i])
    return writer.paths


def header_of(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    return json.loads(data[8:8 + n]), data[8 + n:]


def assert_same_windows(s, w):
    np.testing.assert_array_equal(s.samples, w["samples"])
    np.testing.assert_array_equal(s.history, w["history"])
    np.testing.assert_array_equal(s.agent, w["agent"])
    np.testing.assert_array_equal(s.frame, w["frame"])
    assert s.scene_names == [w["scenes"][i] for i in w["scene"]]
    for name in ("scores", "future"):
        if w.get(name) is None:
            assert s[name] is None, name
        else:
            np.testing.assert_array_equal(s[name], w[name])


# ---------------------------------------------------------------- the page's writer and ours

def test_docs_numpy_writer_output_reads_back_equal_and_matches_the_python_writer(work, capfd):
    w = random_windows(1)
    doc = os.path.join(work, "doc_set.safetensors")
    doc_write_set()(doc, w["samples"], w["history"], w["scene"], w["agent"], w["frame"],
                    w["scenes"], 0.4, scores=w["scores"], future=w["future"])
    s = read_prediction_set(doc)
    assert_same_windows(s, w)
    assert (s.windows, s.M, s.T_p, s.T_f, s.S, s.dt, s.model) == (7, 20, 8, 12, None, 0.4,
                                                                   "my-model")
    assert s.scenes == ["zeta", "alpha", "mid"] and s.hash_verified == [False]
    assert "has no content hash" in capfd.readouterr().err

    ours = os.path.join(work, "writer_set.safetensors")
    assert write_with_writer(ours, w) == [ours]
    t = read_prediction_set(ours)
    assert_same_windows(t, w)
    assert t.hash_verified == [True]
    # The same table and the same data buffer, byte for byte; the metadata differs only in the
    # hash and in how the scenes array is spaced.
    doc_header, doc_data = header_of(doc)
    our_header, our_data = header_of(ours)
    assert our_data == doc_data
    doc_meta, our_meta = doc_header.pop("__metadata__"), our_header.pop("__metadata__")
    assert {k: (v["dtype"], v["shape"]) for k, v in our_header.items()} == \
        {k: (v["dtype"], v["shape"]) for k, v in doc_header.items()}
    assert our_meta.pop("dice_sha256") == t.file_hashes[0]
    assert json.loads(our_meta.pop("scenes")) == json.loads(doc_meta.pop("scenes"))
    assert our_meta == doc_meta
    # Our header is dice's layout: compact, sorted, padded to 8 bytes.
    with open(ours, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        text = f.read(n).decode()
    assert n % 8 == 0 and text.rstrip(" ") == json.dumps(
        json.loads(text), sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    # A file without a hash: its identity hashes the computed content hash.
    table = [(k, v["dtype"], v["shape"]) for k, v in doc_header.items()]
    computed = safetensors_io.content_hash(header_of(doc)[0]["__metadata__"], table, doc_data)
    expected = hashlib.sha256(b"dice-prediction-set-v1\0" + computed.encode() + b"\0")
    assert prediction_set_hash(doc) == s.sha256 == expected.hexdigest()


def test_reader_widens_f16_and_bf16_and_reads_i32_ids(work):
    w = random_windows(2, N=3, M=4, T_p=5, T_f=6)
    # values a quarter apart are exact in F16 and BF16
    for name in ("samples", "history", "scores"):
        w[name] = (np.round(w[name] * 4) / 4).astype("<f4")
    path = os.path.join(work, "widen.safetensors")
    tensors = {"samples": ("F16", w["samples"].astype("<f2")),
               "history": ("BF16", (w["history"].view("<u4") >> 16).astype("<u2")),
               "scores": ("BF16", (w["scores"].view("<u4") >> 16).astype("<u2")),
               "scene": ("I64", w["scene"].astype("<i8")),
               "agent": ("I32", w["agent"].astype("<i4")),
               "frame": ("I32", w["frame"].astype("<i4"))}
    write_raw(path, tensors, base_metadata(w))
    s = read_prediction_set(path)
    np.testing.assert_array_equal(s.samples, w["samples"])
    np.testing.assert_array_equal(s.history, w["history"])
    np.testing.assert_array_equal(s.scores, w["scores"])
    assert s.agent.dtype == np.int64 and s.agent.tolist() == w["agent"].tolist()
    assert s.future is None


def test_model_weights_reader_still_refuses_integer_dtypes(work):
    path = os.path.join(work, "for_weights_reader.safetensors")
    write_with_writer(path, random_windows(3, N=2, M=3))
    with pytest.raises(safetensors_io.SafetensorsError,
                       match=r"dtype \"I(32|64)\" is not supported \(expected F32, F16 or BF16\)"):
        safetensors_io.read(path)


# ---------------------------------------------------------------- optional tensors, splits

def test_every_optional_tensor_round_trips(work):
    rng = np.random.default_rng(4)
    M, T_p, T_f, S = 6, 5, 7, 3
    path = os.path.join(work, "optional.safetensors")
    added = []
    with PredictionSetWriter(path, samples=M, history_steps=T_p, future_steps=T_f, dt=0.25,
                             model="flow, ETH", source="ckpt/epoch_12.pt", steps=S,
                             states_frame="agent", states_kind="velocities", states_scale=0.6,
                             step_labels=["t = 0", "t = 0.5", "t = 1"]) as w:
        for i in range(5):
            neighbours = [(int(rng.integers(-5, 10 ** 9)), rng.normal(size=(T_p, 2)),
                           rng.integers(0, 2, size=T_p)) for _ in range(i % 3)]
            for b in range(len(neighbours)):  # a neighbour seen at least once: not padding
                neighbours[b][2][-1] = 1
            window = dict(history=rng.normal(size=(T_p, 2)), samples=rng.normal(size=(M, T_f, 2)),
                          scene=["ünïcode scene", "b"][i % 2], agent=i - 2, frame=-10 ** 12 + i,
                          scores=rng.normal(size=M), future=rng.normal(size=(T_f, 2)),
                          states=rng.normal(size=(S, M, T_f, 2)), neighbours=neighbours)
            w.add(**window)
            added.append(window)
    s = read_prediction_set(path)
    assert (s.windows, s.M, s.T_p, s.T_f, s.S, s.dt) == (5, M, T_p, T_f, S, 0.25)
    assert (s.model, s.source, s.states_frame, s.states_kind, s.states_scale, s.step_labels) == \
        ("flow, ETH", "ckpt/epoch_12.pt", "agent", "velocities", 0.6,
         ["t = 0", "t = 0.5", "t = 1"])
    assert s.scenes == ["ünïcode scene", "b"]
    assert s.neighbours.shape == (5, 2, T_p, 2)  # B: the most neighbours of a window
    for i, a in enumerate(added):
        for name in ("history", "samples", "scores", "future", "states"):
            np.testing.assert_array_equal(s[name][i], np.asarray(a[name], np.float32))
        assert (s.scene_names[i], s.agent[i], s.frame[i]) == (a["scene"], a["agent"], a["frame"])
        got = s.window_neighbours(i)
        assert [g[0] for g in got] == [n[0] for n in a["neighbours"]]
        for (_, gh, gv), (_, h, v) in zip(got, a["neighbours"]):
            np.testing.assert_array_equal(gh, np.asarray(h, np.float32))
            np.testing.assert_array_equal(gv, v)
    meta = header_of(path)[0]["__metadata__"]
    assert (meta["steps"], meta["states_frame"], meta["states_kind"], meta["states_scale"]) == \
        ("3", "agent", "velocities", "0.6")
    assert meta["dt"] == "0.25" and meta["windows"] == "5" and meta["scenes"] == \
        '["ünïcode scene","b"]'


def test_a_trace_recorders_recording_is_appended_with_its_states(work):
    rng = np.random.default_rng(5)
    history = np.cumsum(rng.normal(0.4, 0.1, size=(8, 2)), axis=0)
    future = history[-1] + np.cumsum(rng.normal(0.4, 0.1, size=(12, 2)), axis=0)
    rec = recorder.TraceRecorder(history, dt=0.4, future=future, scene="students003",
                                 agent=17, frame=840, states_frame="world",
                                 states_kind="velocities", scale=0.6,
                                 neighbours=[(3, history + 1.0, [1] * 8)])
    for t in (0.0, 0.5):
        rec.record_step(t, rng.normal(size=(10, 12, 2)), label=f"t = {t}")
    world = rec.finish(rng.normal(size=(10, 12, 2)), scores=rng.normal(size=10))
    trace_path = os.path.join(work, "recorded_trace.json")
    rec.write(trace_path)
    path = os.path.join(work, "recorded.safetensors")
    with PredictionSetWriter(path, samples=10, history_steps=8, future_steps=12, dt=0.4,
                             steps=2, states_frame="world", states_kind="velocities",
                             states_scale=0.6, step_labels=["t = 0.0", "t = 0.5"]) as w:
        w.add_recording(rec)
        w.add_recording(rec.to_json(), frame=841)
        w.add_recording(recorder.read_trace(trace_path), scene="again")
    s = read_prediction_set(path)
    assert s.scene_names == ["students003", "students003", "again"]
    assert s.frame.tolist() == [840, 841, 840] and s.agent.tolist() == [17, 17, 17]
    for i in range(3):
        np.testing.assert_array_equal(s.samples[i], world)
        np.testing.assert_array_equal(s.scores[i], rec.scores)
        np.testing.assert_array_equal(s.states[i], np.stack([st["y"] for st in rec.steps]))
        np.testing.assert_array_equal(s.history[i], history.astype(np.float32))
        np.testing.assert_array_equal(s.future[i], future.astype(np.float32))
        assert [n[0] for n in s.window_neighbours(i)] == [3]
    # The set's states must be declared in the recording's units; without steps the set
    # keeps no states.
    other = PredictionSetWriter(os.path.join(work, "other.safetensors"), samples=10,
                                history_steps=8, future_steps=12, dt=0.4, steps=2)
    with pytest.raises(PredictionSetError, match="world velocities at scale 0.6"):
        other.add_recording(rec)
    plain = os.path.join(work, "no_states.safetensors")
    with PredictionSetWriter(plain, samples=10, history_steps=8, future_steps=12, dt=0.4) as w:
        w.add_recording(rec)
    assert read_prediction_set(plain).states is None


def test_split_files_read_as_one_set_with_the_identity_of_their_hashes(work, checks):
    w = random_windows(6, N=8, M=5, scenes=("a", "b", "c", "d"))
    folder = os.path.join(work, "split")
    os.makedirs(folder)
    whole = os.path.join(work, "whole.safetensors")
    write_with_writer(whole, w)
    paths = write_with_writer(os.path.join(folder, "set.safetensors"), w,
                              max_windows_per_file=3)
    names = [os.path.basename(p) for p in paths]
    checks.check(predictions.part_path("out/set.safetensors", 1) ==
                 "out/set.part-0001.safetensors" and predictions.part_path(
                     "out/eth.dpred.safetensors", 0) == "out/eth.dpred.part-0000.safetensors",
                 "part_path: .part-NNNN before the extension")
    checks.check(names == ["set.part-0000.safetensors", "set.part-0001.safetensors",
                           "set.part-0002.safetensors"], f"part names {names}")
    checks.check(sorted(os.listdir(folder)) == names, f"nothing else written: "
                 f"{os.listdir(folder)}")
    metas = [header_of(p)[0]["__metadata__"] for p in paths]
    checks.check([m["windows"] for m in metas] == ["3", "3", "2"], "3, 3 and 2 windows")
    checks.check([json.loads(m["scenes"]) for m in metas] == [["a", "b", "c"], ["d", "a", "b"],
                                                              ["c", "d"]],
                 "each file names its own scenes in first-seen order")
    one = read_prediction_set(whole)
    hand = hashlib.sha256(b"dice-prediction-set-v1\0" + b"".join(
        m["dice_sha256"].encode() + b"\0" for m in metas)).hexdigest()
    for given in (paths, folder, ",".join(paths)):
        s = read_prediction_set(given)
        assert_same_windows(s, w)
        checks.check(s.paths == paths, f"{given!r}: files in order")
        checks.check(s.sha256 == hand, f"{given!r}: identity {s.sha256} = hand {hand}")
        checks.check(prediction_set_hash(given) == hand, f"{given!r}: prediction_set_hash")
    checks.check(one.sha256 != hand and one.sha256 == hashlib.sha256(
        b"dice-prediction-set-v1\0" + one.file_hashes[0].encode() + b"\0").hexdigest(),
        "the unsplit file is another set with its own identity")
    for key in ("samples", "history", "agent", "frame", "scores", "future"):
        checks.check(np.array_equal(read_prediction_set(folder)[key], one[key]),
                     f"{key}: split = whole")
    checks.finish()


def test_split_files_that_disagree_are_refused(work):
    a = os.path.join(work, "disagree_a.safetensors")
    b = os.path.join(work, "disagree_b.safetensors")
    write_with_writer(a, random_windows(7, N=2, M=5))
    write_with_writer(b, random_windows(8, N=2, M=6))
    with pytest.raises(PredictionSetError) as e:
        read_prediction_set([a, b])
    assert str(e.value).startswith(b) and "metadata samples" in str(e.value)
    c = os.path.join(work, "disagree_c.safetensors")
    w = random_windows(9, N=2, M=5)
    w["scores"] = None
    write_with_writer(c, w)
    with pytest.raises(PredictionSetError, match="has no tensor 'scores'"):
        read_prediction_set([a, c])


# ---------------------------------------------------------------- refusals

def base_metadata(w, **extra):
    N, M, T_f, _ = w["samples"].shape
    meta = {"format": "dice-predictions", "version": "1", "windows": str(N), "samples": str(M),
            "history_steps": str(w["history"].shape[1]), "future_steps": str(T_f),
            "dt": "0.4", "scenes": json.dumps(w["scenes"])}
    meta.update(extra)
    return meta


def write_raw(path, tensors, metadata):
    """A safetensors file of {name: (dtype name, array)} as given, no hash added."""
    header, blobs, offset = {"__metadata__": metadata}, [], 0
    for name in sorted(tensors):
        dtype, a = tensors[name]
        blob = np.ascontiguousarray(a).tobytes()
        header[name] = {"dtype": dtype, "shape": list(a.shape),
                        "data_offsets": [offset, offset + len(blob)]}
        offset += len(blob)
        blobs.append(blob)
    text = json.dumps(header).encode()
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + b"".join(blobs))


def good_tensors(w):
    N, T_p = w["history"].shape[:2]
    rng = np.random.default_rng(0)
    return {"samples": ("F32", w["samples"].copy()), "history": ("F32", w["history"].copy()),
            "scene": ("I32", w["scene"].copy()), "agent": ("I64", w["agent"].copy()),
            "frame": ("I64", w["frame"].copy()), "scores": ("F32", w["scores"].copy()),
            "future": ("F32", w["future"].copy()),
            "neighbours": ("F32", rng.normal(size=(N, 2, T_p, 2)).astype("<f4")),
            "neighbour_valid": ("U8", rng.integers(0, 2, size=(N, 2, T_p)).astype("u1")),
            "neighbour_id": ("I64", np.arange(2 * N, dtype="<i8").reshape(N, 2))}


def _nan_sample(t, m):
    t["samples"][1][1][2, 3, 0] = np.nan


def _far_frame(t, m):
    t["frame"][1][2] = 10 ** 12 + 1


def _mask_two(t, m):
    t["neighbour_valid"][1][0, 1, 2] = 2


def _scene_out_of_range(t, m):
    t["scene"][1][1] = 3


def _unknown_key(t, m):
    m["colour"] = "blue"


def _unknown_tensor(t, m):
    t["extra"] = ("F32", np.zeros(3, "<f4"))


def _i64_samples(t, m):
    t["samples"] = ("I64", np.round(t["samples"][1]).astype("<i8"))


def _million_windows(t, m):
    m["windows"] = str(10 ** 6)


# case: (the change, the Python reader's message, what dice's one line must name too)
REFUSALS = {
    "NaN sample": (_nan_sample, "samples[1][2][3][0]: NaN; every position must be finite",
                   "samples[1][2][3][0]: NaN"),
    "frame 10^12 + 1": (_far_frame, "frame[2]: 1000000000001; every frame must be within",
                        "frame[2]: 1000000000001"),
    "mask value 2": (_mask_two, "neighbour_valid[0][1][2]: 2; every mask value must be 0 or 1",
                     "neighbour_valid[0][1][2]: 2"),
    "scene index out of range": (_scene_out_of_range, "scene[1]: 3 is not an index into scenes",
                                 "scene[1]: 3"),
    "unknown metadata key": (_unknown_key, "metadata key \"colour\" is not one", "colour"),
    "unknown tensor": (_unknown_tensor, "tensor 'extra' is not one", "extra"),
    "I64 samples": (_i64_samples, "tensor 'samples': dtype I64 is not allowed (expected F32, "
                                  "F16 or BF16)", "dtype I64"),
    "10^6 windows declared, 3 held": (_million_windows, "tensor 'samples': shape [3, 4, 6, 2] "
                                      "does not match the metadata (windows = 1000000",
                                      "shape [3, 4, 6, 2]"),
}


def refused_file(case, work):
    """The file of a REFUSALS case (and a good one beside it, read without complaint)."""
    w = random_windows(10, N=3, M=4, T_p=5, T_f=6)
    tensors, meta = good_tensors(w), base_metadata(w)
    good = os.path.join(work, "good.safetensors")
    write_raw(good, tensors, meta)
    read_prediction_set(good)
    REFUSALS[case][0](tensors, meta)
    path = os.path.join(work, f"bad_{re.sub(r'[^a-z0-9]+', '_', case.lower())}.safetensors")
    write_raw(path, tensors, meta)
    return path


@pytest.mark.parametrize("case", list(REFUSALS))
def test_reader_refuses_with_one_line_naming_the_field(case, work):
    path = refused_file(case, work)
    expected = REFUSALS[case][1]
    with pytest.raises(PredictionSetError) as e:
        read_prediction_set(path)
    message = str(e.value)
    assert "\n" not in message and message.startswith(path + ": ") and expected in message, \
        message


def flipped_file(work):
    path = os.path.join(work, "flipped.safetensors")
    write_with_writer(path, random_windows(11, N=3, M=4))
    with open(path, "rb") as f:
        data = bytearray(f.read())
    data[-5] ^= 0x10
    with open(path, "wb") as f:
        f.write(data)
    return path


def test_reader_refuses_a_flipped_bit_by_its_content_hash(work):
    path = flipped_file(work)
    with pytest.raises(PredictionSetError) as e:
        read_prediction_set(path)
    assert "\n" not in str(e.value) and str(e.value).startswith(f"{path}: content hash mismatch")
    with pytest.raises(PredictionSetError, match="content hash mismatch"):
        prediction_set_hash(path)


def _writer(work, **kw):
    args = dict(samples=4, history_steps=5, future_steps=6, dt=0.4)
    args.update(kw)
    return PredictionSetWriter(os.path.join(work, "refused.safetensors"), **args)


def _window(**kw):
    rng = np.random.default_rng(12)
    w = dict(history=rng.normal(size=(5, 2)), samples=rng.normal(size=(4, 6, 2)), scene="s",
             agent=1, frame=10)
    w.update(kw)
    return w


WRITER_REFUSALS = {
    "NaN sample": ([{"samples": np.where(np.arange(48).reshape(4, 6, 2) == 17, np.nan, 0.0)}],
                   "window 0: samples[1][2][1]: NaN; every position must be finite"),
    "value past float32": ([{"history": np.full((5, 2), 1e39)}],
                           "window 0: history[0][0]: 1e+39 (past float32)"),
    "frame 10^12 + 1": ([{"frame": 10 ** 12 + 1}], "window 0: frame: expected an integer within "
                                                   "±10^12, got 1000000000001"),
    "mask value 2": ([{"neighbours": [(4, np.zeros((5, 2)), [0, 1, 1, 2, 1])]}],
                     "window 0: neighbours[0] valid[3]: 2; every mask value must be 0 or 1"),
    "wrong shape": ([{"samples": np.zeros((4, 5, 2))}],
                    "window 0: samples: expected shape [M, T_f, 2] = [4, 6, 2], got [4, 5, 2]"),
    "scores after a window without": ([{}, {"scores": np.zeros(4)}],
                                      "window 1: scores: given, but window 0 had none"),
    "neighbours missing after a window with": (
        [{"neighbours": []}, {}], "window 1: neighbours: missing, but window 0 had them"),
    "states without steps": ([{"states": np.zeros((2, 4, 6, 2))}],
                             "window 0: states: given, but the set has no steps"),
    "agent not an integer": ([{"agent": 1.5}], "window 0: agent: expected an integer"),
}


@pytest.mark.parametrize("case", list(WRITER_REFUSALS))
def test_writer_refuses_with_one_line_naming_the_window_and_field(case, work):
    windows, expected = WRITER_REFUSALS[case]
    writer = _writer(work)
    with pytest.raises(PredictionSetError) as e:
        for kw in windows:
            writer.add(**_window(**kw))
    assert "\n" not in str(e.value) and expected in str(e.value), str(e.value)


def test_writer_refuses_sizes_past_the_readers_limits_and_an_empty_set(work):
    for kw, expected in ((dict(samples=10001), "samples: expected an integer in [1, 10000]"),
                         (dict(future_steps=1001), "future_steps: expected an integer in "
                                                   "[1, 1000]"),
                         (dict(steps=100001), "steps: expected an integer in [1, 100000]"),
                         (dict(dt=0.0), "dt: expected a number in [1e-9, 1e9]"),
                         (dict(states_kind="velocity"), "states_kind: expected positions"),
                         (dict(states_frame="agent"), "pass steps (S) too")):
        with pytest.raises(PredictionSetError, match=re.escape(expected)):
            _writer(work, **kw)
    writer = _writer(work, steps=2)
    with pytest.raises(PredictionSetError, match=r"window 0: states: required, the set has "
                                                 r"steps = 2"):
        writer.add(**_window())
    with pytest.raises(PredictionSetError, match="no windows were added"):
        _writer(work).close()


# ---------------------------------------------------------------- dice eval --predictions

@pytest.fixture(scope="module")
def dice_with_predictions(dice):
    """The dice binary, where its `dice eval` reads prediction sets."""
    r = subprocess.run([dice, "eval", "--help"], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True)
    if "--predictions" not in r.stdout:
        pytest.skip(f"{dice}: `dice eval --help` does not mention --predictions (a dice built "
                    "before prediction sets, docs/predictions.md); rebuild it to run this test")
    return dice


def eval_predictions(dice, set_path, out, *flags):
    r = subprocess.run([dice, "eval", "--predictions", set_path, "--json", out, *flags],
                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=240)
    return r


def outcome(r):
    """How a dice run ended, for a failed assertion."""
    how = f"killed by signal {-r.returncode}" if r.returncode < 0 else f"exit {r.returncode}"
    return f"{how}; stderr:\n{r.stderr[-2000:]}"


def min_ade_fde(samples, future):
    """Per window: minADE and minFDE (each minimised on its own) over the given samples."""
    d = np.linalg.norm(samples.astype(np.float64) - future.astype(np.float64)[:, None], axis=-1)
    return d.mean(axis=-1).min(axis=1), d[:, :, -1].min(axis=1)


def test_dice_eval_predictions_reports_numpys_min_ade_and_fde_of_the_first_k(
        dice_with_predictions, work, checks):
    w = random_windows(13, N=10, M=20)
    path = os.path.join(work, "eval_set.safetensors")
    doc_write_set()(path, w["samples"], w["history"], w["scene"], w["agent"], w["frame"],
                    w["scenes"], 0.4, scores=w["scores"], future=w["future"])
    out = os.path.join(work, "eval_set.json")
    r = eval_predictions(dice_with_predictions, path, out, "--selections",
                         "first,random,nms:0.5,clustering:0.3,kmedoids", "--ks", "1,5",
                         "--per-agent")
    assert r.returncode == 0, outcome(r)
    with open(out) as f:
        j = json.load(f)
    checks.check(j["agents"] == 10, f"agents {j['agents']} = 10 windows")
    labels = [s["label"] for s in j["selections"]]
    checks.check(len(labels) == 5, f"five selections: {labels}")
    first = [s for s in j["selections"] if s["label"].startswith("first")]
    assert len(first) == 1, f"one selection labelled first…: {labels}"
    at = {row["K"]: row for row in first[0]["at_k"]}
    checks.check(sorted(at) == [1, 5], f"K values {sorted(at)}")
    for K in (1, 5):
        ade, fde = min_ade_fde(w["samples"][:, :K], w["future"])
        for name, mine in (("min_ade", ade.mean()), ("min_fde", fde.mean())):
            theirs = at.get(K, {}).get(name, float("nan"))
            checks.check(abs(theirs - mine) <= 1e-5, f"first, K = {K}: {name} {theirs} = "
                         f"numpy {mine}")
    ade, fde = min_ade_fde(w["samples"], w["future"])
    for name, mine in (("min_ade", ade.mean()), ("min_fde", fde.mean())):
        theirs = j["oracle"][name]
        checks.check(abs(theirs - mine) <= 1e-5, f"oracle {name} {theirs} = numpy {mine} "
                     "(all M)")
    per = j.get("per_agent", [])
    checks.check([a["index"] for a in per] == list(range(10)),
                 "per_agent: windows 0 … 9 in order")
    for a in per[:10]:
        i = a["index"]
        checks.check((a["scene"], a["agent"], a["frame"]) ==
                     (w["scenes"][w["scene"][i]], int(w["agent"][i]), int(w["frame"][i])),
                     f"per_agent[{i}]: scene, agent, frame of window {i}")
        checks.check(abs(a["oracle_ade"] - ade[i]) <= 1e-5 and abs(a["oracle_fde"] - fde[i])
                     <= 1e-5, f"per_agent[{i}]: oracle ADE/FDE = numpy")
    recorded = j.get("predictions_sha256", j.get("run", {}).get("predictions_sha256"))
    checks.check(recorded == prediction_set_hash(path),
                 f"predictions_sha256 {recorded} = the set's identity")
    checks.finish()


def test_dice_eval_reads_a_split_set_as_the_single_file(dice_with_predictions, work, checks):
    w = random_windows(14, N=9, M=12)
    whole = os.path.join(work, "eval_whole.safetensors")
    write_with_writer(whole, w)
    folder = os.path.join(work, "eval_split")
    os.makedirs(folder)
    paths = write_with_writer(os.path.join(folder, "set.safetensors"), w, max_windows_per_file=4)
    results = {}
    for name, given in (("whole", whole), ("folder", folder), ("list", ",".join(paths))):
        out = os.path.join(work, f"eval_{name}.json")
        r = eval_predictions(dice_with_predictions, given, out, "--selections",
                             "first,random,nms:0.5,clustering:0.3,kmedoids", "--ks", "1,5")
        assert r.returncode == 0, outcome(r)
        with open(out) as f:
            results[name] = json.load(f)
    for name in ("folder", "list"):
        for key in ("selections", "oracle", "agents"):
            checks.check(results[name][key] == results["whole"][key],
                         f"{name}: {key} as the single file's")
        recorded = results[name].get("predictions_sha256",
                                     results[name].get("run", {}).get("predictions_sha256"))
        checks.check(recorded == prediction_set_hash(paths), f"{name}: predictions_sha256 "
                     "is the split set's identity")
    checks.finish()


def test_dice_eval_predictions_refuses_a_set_without_future_and_nms_without_scores(
        dice_with_predictions, work):
    w = random_windows(15, N=3, M=6)
    no_future = os.path.join(work, "no_future.safetensors")
    write_with_writer(no_future, dict(w, future=None))
    r = eval_predictions(dice_with_predictions, no_future, os.path.join(work, "nf.json"))
    lines = error_lines(r)
    assert r.returncode == 1 and len(lines) == 1 and "future" in lines[0], outcome(r)
    no_scores = os.path.join(work, "no_scores.safetensors")
    write_with_writer(no_scores, dict(w, scores=None))
    r = eval_predictions(dice_with_predictions, no_scores, os.path.join(work, "ns.json"),
                         "--selections", "nms:0.5,clustering:0.3", "--ks", "1,5")
    lines = error_lines(r)
    assert r.returncode == 1 and len(lines) == 1 and "score" in lines[0], outcome(r)
    assert not os.path.exists(os.path.join(work, "ns.json"))


def error_lines(r):
    """stderr's lines other than notes (dice's refusal is one line)."""
    return [line for line in r.stderr.splitlines() if line.strip() and
            not line.startswith("note:")]


@pytest.mark.parametrize("case", list(REFUSALS) + ["flipped bit"])
def test_dice_eval_refuses_each_set_the_python_reader_refuses(case, dice_with_predictions, work):
    if case == "flipped bit":
        path, named = flipped_file(work), "content hash mismatch"
    else:
        path, named = refused_file(case, work), REFUSALS[case][2]
    out = os.path.join(work, "refused.json")
    r = eval_predictions(dice_with_predictions, path, out)
    lines = error_lines(r)
    assert r.returncode == 1 and len(lines) == 1 and path in lines[0] and named in lines[0], \
        outcome(r)
    assert not os.path.exists(out)


def test_dice_eval_measures_a_set_without_scores_with_the_selectors_that_need_none(
        dice_with_predictions, work, checks):
    w = random_windows(16, N=6, M=10)
    path = os.path.join(work, "unscored.safetensors")
    write_with_writer(path, dict(w, scores=None))
    out = os.path.join(work, "unscored.json")
    r = eval_predictions(dice_with_predictions, path, out, "--selections",
                         "first,random,clustering:0.3,kmedoids", "--ks", "1,5")
    assert r.returncode == 0, outcome(r)
    with open(out) as f:
        j = json.load(f)
    first = [s for s in j["selections"] if s["label"].startswith("first")][0]
    for row in first["at_k"]:
        ade, fde = min_ade_fde(w["samples"][:, :row["K"]], w["future"])
        checks.check(abs(row["min_ade"] - ade.mean()) <= 1e-5 and
                     abs(row["min_fde"] - fde.mean()) <= 1e-5,
                     f"first, K = {row['K']}: {row['min_ade']}, {row['min_fde']} = numpy "
                     f"{ade.mean()}, {fde.mean()}")
    checks.check(j["mean_rank_corr"] is None, "no scores: no rank correlation")
    checks.finish()


def test_dice_eval_reads_every_optional_tensor_the_python_writer_writes(
        dice_with_predictions, work, checks):
    rng = np.random.default_rng(17)
    w = random_windows(17, N=4, M=8)
    for name, nb in (("neighbours_and_states", True), ("no_neighbour_rows", False)):
        path = os.path.join(work, f"optional_{name}.safetensors")
        with PredictionSetWriter(path, samples=8, history_steps=8, future_steps=12, dt=0.4,
                                 steps=2, states_frame="agent", states_kind="displacements",
                                 states_scale=2.0, step_labels=["η = 2", "η = 1"]) as writer:
            for i in range(4):
                neighbours = [(5 + b, w["history"][i] + 1.0 + b, [0] * 3 + [1] * 5)
                              for b in range(i % 3)] if nb else []
                writer.add(w["history"][i], w["samples"][i], w["scenes"][w["scene"][i]],
                           int(w["agent"][i]), int(w["frame"][i]), scores=w["scores"][i],
                           future=w["future"][i], states=rng.normal(size=(2, 8, 12, 2)) * 0.1,
                           neighbours=neighbours)
        out = os.path.join(work, f"optional_{name}.json")
        r = eval_predictions(dice_with_predictions, path, out, "--selections", "first,nms:0.5",
                             "--ks", "1,5")
        if not checks.check(r.returncode == 0, f"{name}: dice eval exit {r.returncode} "
                            f"{r.stderr.strip()[-300:]}"):
            continue
        with open(out) as f:
            j = json.load(f)
        row = [s for s in j["selections"] if s["label"].startswith("first")][0]["at_k"][1]
        ade, fde = min_ade_fde(w["samples"][:, :5], w["future"])
        checks.check(abs(row["min_ade"] - ade.mean()) <= 1e-5 and
                     abs(row["min_fde"] - fde.mean()) <= 1e-5, f"{name}: first, K = 5 = numpy")
    checks.finish()


def close_numbers(a, b, path=""):
    """Paths where two JSON values differ past the rounding of positions to float32 in the set
    (1e-6 relative, or 1e-5 m: the constant-velocity reference extrapolates the last step's
    rounding 12 times)."""
    if isinstance(a, dict):
        return [d for k in a for d in close_numbers(a[k], b.get(k), f"{path}.{k}")]
    if isinstance(a, list):
        if not isinstance(b, list) or len(a) != len(b):
            return [path]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in close_numbers(x, y,
                                                                              f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, (int, float)):
        return [] if abs(a - b) <= max(1e-5, 1e-6 * abs(a)) else [f"{path}: {a} vs {b}"]
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


def test_dice_eval_write_predictions_reads_strictly_rewrites_identically_and_measures_the_same(
        dice_with_predictions, source_dir, work, checks):
    model = os.path.join(source_dir, "assets", "models", "tiny.safetensors")
    scene = os.path.join(source_dir, "assets", "scenes", "pedestrians.json")
    flags = ["--selections", "nms:0.5,clustering:0.3,kmedoids,random", "--ks", "1,5"]
    written = os.path.join(work, "model_run.safetensors")
    model_json = os.path.join(work, "model_run.json")
    r = subprocess.run([dice_with_predictions, "eval", "--model", model, "--scene", scene,
                        "--samples", "10", "--steps", "5", "--limit", "6", *flags, "--json",
                        model_json, "--write-predictions", written], stdout=subprocess.PIPE,
                       stderr=subprocess.PIPE, text=True, timeout=240)
    assert r.returncode == 0, outcome(r)
    s = read_prediction_set(written)
    checks.check(s.hash_verified == [True] and s.windows == 6 and s.M == 10 and
                 s.future is not None and s.scores is not None,
                 f"dice's set read strictly: {s!r}, hash verified {s.hash_verified}")
    # The Python writer, given the same rows, writes the same bytes.
    again = os.path.join(work, "model_run_again.safetensors")
    with PredictionSetWriter(again, samples=s.M, history_steps=s.T_p, future_steps=s.T_f,
                             dt=s.dt, model=s.model, source=s.source) as writer:
        for i in range(s.windows):
            rows = None if s.neighbours is None else [
                (int(s.neighbour_id[i, b]), s.neighbours[i, b], s.neighbour_valid[i, b])
                for b in range(s.neighbours.shape[1])]
            writer.add(s.history[i], s.samples[i], s.scene_names[i], s.agent[i], s.frame[i],
                       scores=s.scores[i], future=s.future[i], neighbours=rows)
    with open(written, "rb") as a, open(again, "rb") as b:
        checks.check(a.read() == b.read(), "PredictionSetWriter rewrites dice's set byte for byte")
    # Measured from the set: the model run's numbers, to float32 rounding.
    set_json = os.path.join(work, "set_run.json")
    r = eval_predictions(dice_with_predictions, written, set_json, *flags)
    assert r.returncode == 0, outcome(r)
    with open(model_json) as f:
        m = json.load(f)
    with open(set_json) as f:
        p = json.load(f)
    for key in ("selections", "oracle", "centrality", "constant_velocity", "agents"):
        differ = close_numbers(m[key], p[key], key)
        checks.check(not differ, f"{key}: the set's = the model run's "
                     f"{'; '.join(differ[:3])}")
    checks.check(p.get("predictions_sha256") == prediction_set_hash(written) == s.sha256,
                 "predictions_sha256 = the set's identity")
    checks.finish()
