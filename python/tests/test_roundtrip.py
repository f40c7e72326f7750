"""dice weights files through Python and back (CTest: python_roundtrip).

- C++-written files (the bundled tiny, tiny-eth and eth models, a map + offsets config from
  `dice model init`, a `dice model set-selection` file) loaded and saved by Python: every
  tensor's bytes and the metadata equal, the whole file byte-identical; the same through
  `python3 -m dice_torch.convert` to-torch / to-dice.
- `init_like_dice` gives the bytes of `dice model init` for the same seed.
- Python-written files (a changed config, recorded selection settings) are read by
  `dice model info`.
- F16 and BF16 files load in dice and in Python, widened exactly.
- The strict loader refuses a missing, extra, misshapen or non-finite tensor, a foreign format,
  a bad config field and a flipped bit, each with a one-line message naming the file and the
  tensor/field; damaged files are refused by dice and by Python.
"""
import json
import os

import pytest

np = pytest.importorskip("numpy")
pytest.importorskip("torch")

from checks import module_command, run  # noqa: E402

from dice_torch import safetensors_io  # noqa: E402
from dice_torch.config import ConfigError, ModelConfig  # noqa: E402
from dice_torch.init import init_like_dice  # noqa: E402
from dice_torch.model import DiceNet  # noqa: E402
from dice_torch.weights import WeightsError, load_model, read_weights, save_model  # noqa: E402

BUNDLED = ("tiny.safetensors", "tiny-eth.safetensors", "eth.safetensors")


def tensor_bytes(path):
    with open(path, "rb") as f:
        blob = f.read()
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8:8 + n])
    meta = header.pop("__metadata__", {})
    data = blob[8 + n:]
    return {k: (v["dtype"], v["shape"], data[v["data_offsets"][0]:v["data_offsets"][1]])
            for k, v in header.items()}, meta


def read_bytes(path):
    with open(path, "rb") as f:
        return f.read()


@pytest.fixture(scope="module")
def models(source_dir):
    return os.path.join(source_dir, "assets", "models")


@pytest.fixture(scope="module")
def map_config(work):
    path = os.path.join(work, "map_config.json")
    with open(path, "w") as f:
        f.write(ModelConfig.tiny().copy(use_map=True, scorer_offsets=True,
                                        name="map-roundtrip").to_json_text())
    return path


@pytest.fixture(scope="module")
def cpp_files(dice, models, map_config, work):
    """name → a C++-written weights file: the bundled models, a map model from `dice model
    init` and a file with recorded selection settings (metadata "dice_selection")."""
    files = {n: os.path.join(models, n) for n in BUNDLED}
    map_model = os.path.join(work, "map.safetensors")
    code, out = run([dice, "model", "init", "--config", map_config, "--seed", "9", "--out",
                     map_model])
    assert code == 0, f"dice model init map config: {out}"
    files["map.safetensors"] = map_model
    selection_model = os.path.join(work, "selection.safetensors")
    code, out = run([dice, "model", "set-selection", "--model",
                     os.path.join(models, "tiny.safetensors"),
                     "--select", "clustering", "--omega", "0.75", "--radius", "1.5",
                     "--chosen-on", "round-trip test (no split)", "--out", selection_model])
    assert code == 0, f"dice model set-selection: {out}"
    _, meta = tensor_bytes(selection_model)
    assert json.loads(meta.get("dice_selection", "{}")).get("selector") == "clustering", \
        "the set-selection file carries dice_selection (so the round trips test it)"
    files["selection.safetensors"] = selection_model
    return files


CPP_FILES = list(BUNDLED) + ["map.safetensors", "selection.safetensors"]


@pytest.mark.parametrize("name", CPP_FILES)
def test_load_then_save_of_a_dice_file_is_byte_identical(cpp_files, work, checks, name):
    src = cpp_files[name]
    out = os.path.join(work, "py_" + name)
    save_model(load_model(src), out)
    a, ma = tensor_bytes(src)
    b, mb = tensor_bytes(out)
    checks.check(sorted(a) == sorted(b) and all(a[k] == b[k] for k in a),
                 f"{name}: every tensor's dtype, shape and bytes survive load → save "
                 f"({len(a)} tensors)")
    checks.check(ma == mb, f"{name}: metadata identical ({', '.join(sorted(ma))})")
    checks.check(read_bytes(src) == read_bytes(out), f"{name}: whole file byte-identical")
    checks.finish()


# eth.safetensors is left out: the converter's two processes cost seconds; the small files
# cover it.
@pytest.mark.parametrize("name", [n for n in CPP_FILES if n != "eth.safetensors"])
def test_convert_to_torch_then_to_dice_is_byte_identical(cpp_files, work, name):
    src = cpp_files[name]
    pt, back = os.path.join(work, name + ".pt"), os.path.join(work, "back_" + name)
    code1, out1 = run(module_command("dice_torch.convert", "to-torch", src, pt))
    assert code1 == 0, out1
    code2, out2 = run(module_command("dice_torch.convert", "to-dice", pt, back))
    assert code2 == 0, out2
    assert read_bytes(src) == read_bytes(back), f"{name}: to-torch then to-dice changed bytes"


@pytest.mark.parametrize("config, seed", [("tiny", 5), ("map", 3)])
def test_init_like_dice_equals_dice_model_init_byte_for_byte(dice, map_config, work, config,
                                                             seed):
    cfg = map_config if config == "map" else config
    ref = os.path.join(work, f"init_ref_{config}.safetensors")
    code, out = run([dice, "model", "init", "--config", cfg, "--seed", str(seed), "--out", ref])
    assert code == 0, out
    parsed, _, text = read_weights(ref)
    net = init_like_dice(DiceNet(parsed), seed)
    net.config_text = text
    mine = os.path.join(work, f"init_py_{config}.safetensors")
    save_model(net, mine)
    assert read_bytes(ref) == read_bytes(mine), \
        f"init_like_dice(seed {seed}) ≠ dice model init --config {config} --seed {seed}"


def test_dice_reads_the_selection_of_a_python_written_file(dice, cpp_files, work):
    out_path = os.path.join(work, "py_selection_info.safetensors")
    save_model(load_model(cpp_files["selection.safetensors"]), out_path)
    code, out = run([dice, "model", "info", "--model", out_path])
    assert code == 0 and '"cluster_radius":1.5' in out and "round-trip test" in out, out


def test_dice_reads_a_python_written_config(dice, models, work):
    net = load_model(os.path.join(models, "tiny-eth.safetensors"))
    net.config = net.config.copy(tau=0.25, name="changed-by-python")
    changed = os.path.join(work, "changed.safetensors")
    save_model(net, changed)
    code, out = run([dice, "model", "info", "--model", changed])
    assert code == 0 and '"tau": 0.25' in out and "changed-by-python" in out, out


def expect_refusal(checks, tensors, metadata, fragment, what, work):
    path = os.path.join(work, "bad.safetensors")
    safetensors_io.write(path, tensors, metadata)
    try:
        load_model(path)
    except (WeightsError, ConfigError) as e:
        message = str(e)
        checks.check(fragment in message and path in message and "\n" not in message,
                     f"refuses {what}: {message}")
        return
    checks.check(False, f"refuses {what} (it loaded)")


def test_strict_loader_refuses_bad_tensors_and_configs_in_one_line(models, work, checks):
    tensors, meta = safetensors_io.read(os.path.join(models, "tiny.safetensors"))
    missing = dict(tensors)
    del missing["denoiser.concat3._layer.bias"]
    expect_refusal(checks, missing, meta, "denoiser.concat3._layer.bias is missing",
                   "a missing tensor", work)
    expect_refusal(checks, {**tensors, "scorer.extra": np.zeros(3, np.float32)}, meta,
                   "unexpected tensor scorer.extra", "an extra tensor", work)
    expect_refusal(checks, {**tensors, "scorer.down.bias": np.zeros(2, np.float32)}, meta,
                   "scorer.down.bias has shape [2], config expects [1]", "a wrong shape", work)
    expect_refusal(checks, tensors, {**meta, "format": "other"}, 'metadata "format" is "other"',
                   "a foreign format", work)
    bad_config = json.loads(meta["dice_config"])
    bad_config["layer"] = 3
    expect_refusal(checks, tensors, {**meta, "dice_config": json.dumps(bad_config)},
                   'unknown field "layer"', "an unknown config field", work)
    checks.finish()


def test_non_finite_value_is_refused_naming_the_tensor(models, work):
    tensors, meta = safetensors_io.read(os.path.join(models, "tiny.safetensors"))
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
    with pytest.raises(safetensors_io.SafetensorsError) as e:
        load_model(path)
    assert "scorer.down.weight" in str(e.value) and "NaN value at flat index 3" in str(e.value)


def test_flipped_bit_is_refused_by_the_content_hash_in_python_and_dice(dice, models, work):
    tensors, meta = safetensors_io.read(os.path.join(models, "tiny.safetensors"))
    flipped = bytearray(safetensors_io.serialize(tensors, meta))
    flipped[-7] ^= 0x04
    path = os.path.join(work, "flipped.safetensors")
    with open(path, "wb") as f:
        f.write(flipped)
    with pytest.raises(safetensors_io.SafetensorsError, match="content hash mismatch"):
        load_model(path)
    code, out = run([dice, "model", "info", "--model", path])
    assert code == 1 and "content hash mismatch" in out, out


def with_header(h, data):
    text = json.dumps(h, separators=(",", ":")).encode()
    return len(text).to_bytes(8, "little") + text + data


def test_half_precision_files_load_in_dice_and_python_widened_exactly(dice, models, work,
                                                                      checks):
    good = os.path.join(models, "tiny.safetensors")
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
        checks.check(code == 0 and same,
                     f"{dtype} weights load in dice and in Python, widened exactly")
    checks.finish()


def test_damaged_files_are_refused_by_dice_and_python(dice, models, work, checks):
    good = os.path.join(models, "tiny.safetensors")
    blob = read_bytes(good)
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8:8 + n])
    body = blob[8 + n:]
    first = sorted((k for k in header if k != "__metadata__"),
                   key=lambda k: header[k]["data_offsets"][0])
    overlap = json.loads(json.dumps(header))
    overlap[first[1]]["data_offsets"] = [o - 4 for o in overlap[first[1]]["data_offsets"]]
    half = json.loads(json.dumps(header))
    half[first[0]]["dtype"] = "F64"
    raw = with_header(header, body)
    dup_text = raw[8:8 + int.from_bytes(raw[:8], "little")].decode()
    dup_text = dup_text[:-1] + ',"' + first[0] + '":' + json.dumps(header[first[0]]) + "}"
    cases = {
        "a truncated file": blob[:5],
        "a header length past the end": (len(blob)).to_bytes(8, "little") + blob[8:],
        "a header that is not JSON": (4).to_bytes(8, "little") + b"{abc" + body,
        "overlapping tensors": with_header(overlap, body),
        "trailing bytes": with_header(header, body + b"\0\0\0\0"),
        "an unsupported dtype": with_header(half, body),
        "a repeated tensor name": len(dup_text).to_bytes(8, "little") + dup_text.encode() + body,
    }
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
        checks.check(code != 0 and python_message is not None and path in python_message
                     and "\n" not in python_message,
                     f"{what}: refused by dice (exit {code}) and by Python: {python_message}")
    checks.finish()
