"""CTest: dice weights files through Python and back.

usage: test_roundtrip.py DICE_BINARY SOURCE_DIR WORK_DIR
- C++-written files (the bundled tiny, tiny-eth and eth models, and a map + offsets config from
  `dice model init`) loaded and saved by Python: every tensor's bytes and the metadata equal, and
  the whole file is byte-identical; the same through python/convert.py to-torch / to-dice.
- `init_like_dice` gives the bytes of `dice model init` for the same seed.
- A Python-written file with a changed config is accepted by `dice model info`.
- The strict loader refuses a missing, extra, misshapen or non-finite tensor, a foreign format
  and a bad config field, each with a one-line message naming the file and the tensor/field.
"""
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, HERE)
import numpy as np  # noqa: E402

from checks import check, finish, run  # noqa: E402
import torch  # noqa: E402

from dice_torch import safetensors_io  # noqa: E402
from dice_torch.config import ConfigError, ModelConfig  # noqa: E402
from dice_torch.init import init_like_dice  # noqa: E402
from dice_torch.model import DiceNet  # noqa: E402
from dice_torch.weights import WeightsError, load_model, read_weights, save_model  # noqa: E402



def tensor_bytes(path):
    with open(path, "rb") as f:
        blob = f.read()
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8:8 + n])
    meta = header.pop("__metadata__", {})
    data = blob[8 + n:]
    return {k: (v["dtype"], v["shape"], data[v["data_offsets"][0]:v["data_offsets"][1]])
            for k, v in header.items()}, meta


def expect_refusal(tensors, metadata, fragment, what, work):
    path = os.path.join(work, "bad.safetensors")
    safetensors_io.write(path, tensors, metadata)
    try:
        load_model(path)
    except (WeightsError, ConfigError) as e:
        message = str(e)
        check(fragment in message and path in message and "\n" not in message,
              f"refuses {what}: {message}")
        return
    check(False, f"refuses {what} (it loaded)")


def corrupt_files(dice, good, work):
    """Damaged safetensors files: both the C++ loader and the Python reader refuse each one."""
    with open(good, "rb") as f:
        blob = f.read()
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8:8 + n])
    body = blob[8 + n:]

    def with_header(h, data=body):
        text = json.dumps(h, separators=(",", ":")).encode()
        return len(text).to_bytes(8, "little") + text + data

    first = sorted((k for k in header if k != "__metadata__"),
                   key=lambda k: header[k]["data_offsets"][0])
    overlap = json.loads(json.dumps(header))
    overlap[first[1]]["data_offsets"] = [o - 4 for o in overlap[first[1]]["data_offsets"]]
    half = json.loads(json.dumps(header))
    half[first[0]]["dtype"] = "F64"
    raw = with_header(header)
    dup_text = raw[8:8 + int.from_bytes(raw[:8], "little")].decode()
    dup_text = dup_text[:-1] + ',"' + first[0] + '":' + json.dumps(header[first[0]]) + "}"
    cases = {
        "a truncated file": blob[:5],
        "a header length past the end": (len(blob)).to_bytes(8, "little") + blob[8:],
        "a header that is not JSON": (4).to_bytes(8, "little") + b"{abc" + body,
        "overlapping tensors": with_header(overlap),
        "trailing bytes": with_header(header, body + b"\0\0\0\0"),
        "an unsupported dtype": with_header(half),
        "a repeated tensor name": len(dup_text).to_bytes(8, "little") + dup_text.encode() + body,
    }
    # F16 and BF16 files load on both sides, widened to float exactly.
    tensors, meta = safetensors_io.read(good)
    for dtype in ("F16", "BF16"):
        table, chunks, offset = {"__metadata__": meta}, [], 0
        expected = {}
        for name in sorted(tensors):
            v = tensors[name]
            if dtype == "F16":
                half = v.astype("<f2")
                raw_bytes, expected[name] = half.tobytes(), half.astype(np.float32)
            else:
                bits = (v.view(np.uint32) >> 16).astype("<u2")
                raw_bytes = bits.tobytes()
                expected[name] = (bits.astype(np.uint32) << 16).view(np.float32)
            table[name] = {"dtype": dtype, "shape": list(v.shape),
                           "data_offsets": [offset, offset + len(raw_bytes)]}
            offset += len(raw_bytes)
            chunks.append(raw_bytes)
        path = os.path.join(work, dtype + ".safetensors")
        with open(path, "wb") as f:
            f.write(with_header(table, b"".join(chunks)))
        code, _ = run([dice, "model", "info", "--model", path])
        net = load_model(path)
        same = all(np.array_equal(net.state_dict()[k].numpy(), expected[k]) for k in expected)
        check(code == 0 and same, f"{dtype} weights load in dice and in Python, widened exactly")

    for what, data in cases.items():
        path = os.path.join(work, "corrupt.safetensors")
        with open(path, "wb") as f:
            f.write(data)
        code, out = run([dice, "model", "info", "--model", path])
        try:
            load_model(path)
            python_message = None
        except (safetensors_io.SafetensorsError, WeightsError, ConfigError) as e:
            python_message = str(e)
        check(code != 0 and python_message is not None and path in python_message
              and "\n" not in python_message,
              f"{what}: refused by dice (exit {code}) and by Python: {python_message}")


def main():
    dice, source, work = sys.argv[1:4]
    torch.set_num_threads(1)
    os.makedirs(work, exist_ok=True)
    models = os.path.join(source, "assets", "models")
    convert = os.path.join(source, "python", "convert.py")

    map_config = os.path.join(work, "map_config.json")
    with open(map_config, "w") as f:
        f.write(ModelConfig.tiny().copy(use_map=True, scorer_offsets=True,
                                        name="map-roundtrip").to_json_text())
    map_model = os.path.join(work, "map.safetensors")
    code, out = run([dice, "model", "init", "--config", map_config, "--seed", "9", "--out",
                     map_model])
    check(code == 0, f"dice model init map config ({out.strip()})")
    # A file with recorded selection settings (metadata "dice_selection"): Python carries them.
    selection_model = os.path.join(work, "selection.safetensors")
    code, out = run([dice, "model", "set-selection", "--model",
                     os.path.join(models, "tiny.safetensors"),
                     "--select", "clustering", "--omega", "0.75", "--radius", "1.5",
                     "--chosen-on", "round-trip test (no split)", "--out", selection_model])
    check(code == 0, f"dice model set-selection ({out.strip()})")

    for src in [os.path.join(models, n) for n in
                ("tiny.safetensors", "tiny-eth.safetensors", "eth.safetensors")] + [
                    map_model, selection_model]:
        name = os.path.basename(src)
        out = os.path.join(work, "py_" + name)
        save_model(load_model(src), out)
        a, ma = tensor_bytes(src)
        b, mb = tensor_bytes(out)
        check(sorted(a) == sorted(b) and all(a[k] == b[k] for k in a),
              f"{name}: every tensor's dtype, shape and bytes survive load → save ({len(a)} tensors)")
        check(ma == mb, f"{name}: metadata identical ({', '.join(sorted(ma))})")
        with open(src, "rb") as f1, open(out, "rb") as f2:
            check(f1.read() == f2.read(), f"{name}: whole file byte-identical")
        if name == "eth.safetensors":
            continue  # the converter's two processes cost seconds; the small files cover it
        pt, back = os.path.join(work, name + ".pt"), os.path.join(work, "back_" + name)
        code1, _ = run([sys.executable, convert, "to-torch", src, pt])
        code2, _ = run([sys.executable, convert, "to-dice", pt, back])
        with open(src, "rb") as f1, open(back, "rb") as f2:
            check(code1 == 0 and code2 == 0 and f1.read() == f2.read(),
                  f"{name}: convert.py to-torch then to-dice is byte-identical")

    for cfg, seed in (("tiny", 5), (map_config, 3)):
        ref = os.path.join(work, "init_ref.safetensors")
        run([dice, "model", "init", "--config", cfg, "--seed", str(seed), "--out", ref])
        config, _, text = read_weights(ref)
        net = init_like_dice(DiceNet(config), seed)
        net.config_text = text
        mine = os.path.join(work, "init_py.safetensors")
        save_model(net, mine)
        with open(ref, "rb") as f1, open(mine, "rb") as f2:
            check(f1.read() == f2.read(),
                  f"init_like_dice(seed {seed}) = dice model init --config "
                  f"{os.path.basename(cfg)} --seed {seed}, byte for byte")

    _, sel_meta = tensor_bytes(selection_model)
    check(json.loads(sel_meta.get("dice_selection", "{}")).get("selector") == "clustering",
          "the set-selection file carries dice_selection (so the round trips above test it)")
    code, out = run([dice, "model", "info", "--model",
                     os.path.join(work, "py_selection.safetensors")])
    check(code == 0 and '"cluster_radius":1.5' in out and "round-trip test" in out,
          "dice model info reads the selection of a Python-written file")

    net = load_model(os.path.join(models, "tiny-eth.safetensors"))
    net.config = net.config.copy(tau=0.25, name="changed-by-python")
    changed = os.path.join(work, "changed.safetensors")
    save_model(net, changed)
    code, out = run([dice, "model", "info", "--model", changed])
    check(code == 0 and '"tau": 0.25' in out and "changed-by-python" in out,
          "dice model info reads a Python-written config")

    tensors, meta = safetensors_io.read(os.path.join(models, "tiny.safetensors"))
    missing = dict(tensors)
    del missing["denoiser.concat3._layer.bias"]
    expect_refusal(missing, meta, "denoiser.concat3._layer.bias is missing", "a missing tensor",
                   work)
    expect_refusal({**tensors, "scorer.extra": np.zeros(3, np.float32)}, meta,
                   "unexpected tensor scorer.extra", "an extra tensor", work)
    expect_refusal({**tensors, "scorer.down.bias": np.zeros(2, np.float32)}, meta,
                   "scorer.down.bias has shape [2], config expects [1]", "a wrong shape", work)
    expect_refusal(tensors, {**meta, "format": "other"}, 'metadata "format" is "other"',
                   "a foreign format", work)
    bad_config = json.loads(meta["dice_config"])
    bad_config["layer"] = 3
    expect_refusal(tensors, {**meta, "dice_config": json.dumps(bad_config)},
                   'unknown field "layer"', "an unknown config field", work)
    nan = dict(tensors)
    nan["scorer.down.weight"] = tensors["scorer.down.weight"].copy()
    nan["scorer.down.weight"][0, 3] = np.nan
    path = os.path.join(work, "nan.safetensors")
    with open(path, "wb") as f:  # the writer itself refuses NaN, so patch the bytes
        blob = bytearray(safetensors_io.serialize(tensors, meta))
        n = int.from_bytes(blob[:8], "little")
        begin = json.loads(blob[8:8 + n])["scorer.down.weight"]["data_offsets"][0]
        blob[8 + n + begin + 12:8 + n + begin + 16] = np.float32(np.nan).tobytes()
        # A writer that hashed its NaN honestly: the hash matches, so the NaN check speaks.
        header = json.loads(blob[8:8 + n])
        table = [(k, v["dtype"], v["shape"]) for k, v in header.items() if k != "__metadata__"]
        old_hash = header["__metadata__"][safetensors_io.CONTENT_HASH_KEY]
        new_hash = safetensors_io.content_hash(header["__metadata__"], table, bytes(blob[8 + n:]))
        blob[8:8 + n] = bytes(blob[8:8 + n]).replace(old_hash.encode(), new_hash.encode())
        f.write(blob)
    try:
        load_model(path)
        check(False, "refuses a NaN value (it loaded)")
    except safetensors_io.SafetensorsError as e:
        check("scorer.down.weight" in str(e) and "NaN value at flat index 3" in str(e),
              f"refuses a NaN value: {e}")
    # One flipped bit in the data: the content hash refuses it in Python as in dice.
    flipped = bytearray(safetensors_io.serialize(tensors, meta))
    flipped[-7] ^= 0x04
    path = os.path.join(work, "flipped.safetensors")
    with open(path, "wb") as f:
        f.write(flipped)
    try:
        load_model(path)
        check(False, "refuses a flipped bit (it loaded)")
    except safetensors_io.SafetensorsError as e:
        check("content hash mismatch" in str(e), f"refuses a flipped bit: {e}")
    code, out = run([dice, "model", "info", "--model", path])
    check(code == 1 and "content hash mismatch" in out, "dice refuses the same flipped bit")

    corrupt_files(dice, os.path.join(models, "tiny.safetensors"), work)

    finish()
    print("all round-trip checks passed")


if __name__ == "__main__":
    main()
