"""dice weights files ↔ DiceNet (core/model/model_io.cpp, DiceModel's strict tensor checks)."""
import io
import zipfile

import numpy as np
import torch

from . import files, safetensors_io
from .config import ModelConfig
from .model import DiceNet

FORMAT = "dice-model-v1"
# The selection settings chosen on validation for these weights (docs/model.md, "Recorded
# selection"). Python does not use them; it carries the text through unchanged, so a file read
# and written again keeps them byte for byte. dice validates them when it loads the file.
SELECTION_KEY = "dice_selection"


class WeightsError(ValueError):
    pass


def param_shapes(config: ModelConfig):
    """{name: shape} of every tensor the config expects (the C++ `param_specs`)."""
    return {k: tuple(v.shape) for k, v in DiceNet(config).state_dict().items()}


def check_tensors(config, tensors, source):
    """The C++ constructor's checks, in its order and wording: every tensor the config expects
    present with its exact shape and finite, and no tensor it does not expect."""
    advice = ("; the file does not fit this config — re-run `dice train` or pass the matching "
              "--model")
    expected = param_shapes(config)
    for name, shape in expected.items():
        if name not in tensors:
            raise WeightsError(f"{source}: tensor {name} is missing (config expects "
                               f"{_shape(shape)}){advice}")
        got = tuple(tensors[name].shape)
        if got != shape:
            raise WeightsError(f"{source}: tensor {name} has shape {_shape(got)}, config expects "
                               f"{_shape(shape)}{advice}")
        values = _flat_values(tensors[name])
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise WeightsError(f"{source}: tensor {name} holds a non-finite value "
                               f"({values[bad[0]]}) at index {bad[0]}; the weights are corrupt — "
                               "re-run `dice train`")
    for name in sorted(tensors):
        if name not in expected:
            raise WeightsError(f"{source}: unexpected tensor {name} "
                               f"{_shape(tuple(tensors[name].shape))}{advice}")


def _flat_values(tensor):
    """A tensor's values as a flat float32 array; called once its shape has been checked, so the
    copy is no larger than the config allows."""
    if isinstance(tensor, torch.Tensor):
        return tensor.detach().to("cpu", torch.float32).reshape(-1).numpy()
    return np.asarray(tensor).reshape(-1)


def _shape(shape):
    return "[" + ", ".join(str(d) for d in shape) + "]"


def read_weights(path):
    """(config, {name: float32 ndarray}, config_text) of a dice weights file, checked."""
    config, tensors, metadata = _read_checked(path)
    return config, tensors, metadata["dice_config"]


def _read_checked(path):
    tensors, metadata = safetensors_io.read(path)
    fmt = metadata.get("format")
    if fmt != FORMAT:
        shown = "missing" if fmt is None else f'"{fmt}"'
        raise WeightsError(f'{path}: not a dice model (metadata "format" is {shown}, expected '
                           f'"{FORMAT}"); re-run `dice train` or pass a dice weights file')
    if "dice_config" not in metadata:
        raise WeightsError(f'{path}: metadata lacks "dice_config" (the model config); re-run '
                           "`dice train`")
    config = ModelConfig.from_json_text(metadata["dice_config"], path)
    check_tensors(config, tensors, path)
    return config, tensors, metadata


def load_model(path, device="cpu"):
    """A DiceNet with the file's weights (eval mode). net.config_text keeps the stored JSON so
    saving an unchanged config writes the same bytes; net.selection_text the recorded selection
    settings (None when the file has none), which belong to these weights: set it to None
    before saving weights that were changed."""
    config, tensors, metadata = _read_checked(path)
    net = DiceNet(config)
    net.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in tensors.items()}, strict=True)
    net.config_text = metadata["dice_config"]
    net.selection_text = metadata.get(SELECTION_KEY)
    return net.to(device).eval()


def config_json(net):
    text = getattr(net, "config_text", None)
    if text is not None and ModelConfig.from_json_text(text, "stored config") == net.config:
        return text
    return net.config.to_json_text()


def save_model(net, path):
    """Atomic write with the C++ layout: format + dice_config metadata, F32 tensors by name."""
    tensors = {k: v.detach().to("cpu", torch.float32).numpy()
               for k, v in net.state_dict().items()}
    check_tensors(net.config, tensors, path)
    metadata = {"format": FORMAT, "dice_config": config_json(net)}
    selection = getattr(net, "selection_text", None)
    if selection is not None:
        metadata[SELECTION_KEY] = selection
    safetensors_io.write(path, tensors, metadata)


TORCH_FORMAT = "dice-torch-v1"


def save_torch_file(net, path):
    """torch.save of the state dict and the config JSON, written atomically."""
    import io
    buffer = io.BytesIO()
    blob = {"format": TORCH_FORMAT, "dice_config": config_json(net),
            "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}}
    if getattr(net, "selection_text", None) is not None:
        blob[SELECTION_KEY] = net.selection_text
    torch.save(blob, buffer)
    safetensors_io.write_atomic(path, buffer.getvalue())


# What a .pt file may hold: tensors of these dtypes (as the safetensors reader: F32, F16, BF16).
TORCH_DTYPES = (torch.float32, torch.float16, torch.bfloat16)


def torch_load(path, map_location="cpu", max_bytes=files.MAX_TORCH_FILE_BYTES):
    """torch.load(weights_only=True) of the regular file PATH: tensors and plain containers
    only, never code. WeightsError (one line naming the file) for anything it refuses."""
    try:
        data = files.read_regular(path, max_bytes)
    except files.FileError as e:
        raise WeightsError(str(e)) from None
    return torch_load_bytes(data, path, map_location)


def torch_load_bytes(data, source, map_location="cpu"):
    _check_torch_zip(data, source)
    try:
        return torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - every unreadable file gets one line
        raise WeightsError(_refused(source, e)) from None


def _refused(source, e):
    text = " ".join(str(e).split()) or type(e).__name__
    marker = "WeightsUnpickler error: "
    if marker in text:  # torch's advice to retry without weights_only is not ours to give
        text = text[text.index(marker) + len(marker):]
    if len(text) > 200:
        text = text[:200] + "…"
    return (f"{source}: not a readable torch file: torch.load(weights_only=True) refuses it "
            f"({text}); dice reads only tensors and plain containers from a .pt file, never code")


def _check_torch_zip(data, source):
    """What torch.load would trust without checking, checked first: the zip layout of
    torch.save (stored records, one archive folder, no TorchScript code, which torch.load would
    hand to torch.jit.load), and every storage the pickle names has exactly the bytes of its
    record (torch 1.13 reads past the end of a record whose storage claims more)."""
    def fail(what):
        raise WeightsError(f"{source}: {what}")

    if not data.startswith(b"PK\x03\x04"):
        fail("not a torch.save zip file (the format of torch.save since PyTorch 1.6; the "
             "legacy format is not read)")
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except Exception as e:  # noqa: BLE001 - zipfile raises several kinds on damaged input
        fail(f"not a readable zip file ({' '.join(str(e).split())[:200]})")
    names = [i.filename for i in infos]
    if len(set(names)) != len(names):
        fail("a zip record name appears twice")
    pickles = [n for n in names if n.count("/") == 1 and n.endswith("/data.pkl")]
    if len(pickles) != 1:
        fail("not a torch.save file (expected one ARCHIVE/data.pkl record)")
    prefix = pickles[0][:-len("data.pkl")]
    if any(n[len(prefix):] == "constants.pkl" or n[len(prefix):].startswith("code/")
           for n in names):
        fail("is a TorchScript archive (code); dice reads weights only")
    sizes = {}
    for info in infos:
        if not info.filename.startswith(prefix):
            fail(f"zip record {info.filename!r} is outside the archive folder {prefix!r}")
        if info.compress_type != zipfile.ZIP_STORED or info.file_size != info.compress_size:
            fail(f"zip record {info.filename!r} is compressed (torch.save stores records)")
        rest = info.filename[len(prefix):]
        if rest.startswith("data/"):
            sizes[rest[len("data/"):]] = info.file_size
    try:
        pickle_bytes = archive.read(pickles[0])
    except Exception as e:  # noqa: BLE001
        fail(f"zip record {pickles[0]!r} is damaged ({' '.join(str(e).split())[:200]})")

    def persistent_load(pid):
        if not isinstance(pid, tuple) or len(pid) != 5:
            fail("the pickle names a storage in an unknown layout")
        _, storage_type, key, _location, numel = pid
        dtype = torch.uint8 if storage_type is torch.UntypedStorage else \
            getattr(storage_type, "dtype", None)
        if not isinstance(dtype, torch.dtype) or not isinstance(key, str) or \
                not isinstance(numel, int) or numel < 0:
            fail("the pickle names a storage in an unknown layout")
        if key not in sizes:
            fail(f"the pickle names storage {key!r}, which has no zip record")
        nbytes = numel * torch._utils._element_size(dtype)
        if nbytes != sizes[key]:
            fail(f"storage {key!r}: the pickle claims {nbytes} bytes, its zip record holds "
                 f"{sizes[key]}")
        return torch.storage.TypedStorage(wrap_storage=torch.UntypedStorage(nbytes), dtype=dtype)

    from torch import _weights_only_unpickler
    unpickler = _weights_only_unpickler.Unpickler(io.BytesIO(pickle_bytes), encoding="utf-8")
    unpickler.persistent_load = persistent_load
    try:
        unpickler.load()
    except WeightsError:
        raise
    except Exception as e:  # noqa: BLE001 - the same refusal torch.load would give
        raise WeightsError(_refused(source, e)) from None


def check_torch_tensors(tensors, source, what="state_dict"):
    """A loaded dict of name → tensor: dense tensors of a float dtype, nothing else (their
    values are not touched here)."""
    if not isinstance(tensors, dict):
        raise WeightsError(f'{source}: "{what}" must be a dict of tensors, found '
                           f"{type(tensors).__name__}")
    for name, value in tensors.items():
        if not isinstance(name, str):
            raise WeightsError(f'{source}: "{what}" has a key that is not a string ({name!r})')
        if not isinstance(value, torch.Tensor):
            raise WeightsError(f'{source}: "{what}" entry {name} is not a tensor '
                               f"({type(value).__name__})")
        if value.layout != torch.strided or value.is_quantized:
            raise WeightsError(f'{source}: "{what}" entry {name} is not a dense tensor '
                               f"({value.layout})")
        if value.dtype not in TORCH_DTYPES:
            raise WeightsError(f'{source}: "{what}" entry {name} has dtype '
                               f"{str(value.dtype).replace('torch.', '')} (expected float32, "
                               "float16 or bfloat16)")


def load_torch_file(path, device="cpu"):
    blob = torch_load(path)
    if not isinstance(blob, dict) or blob.get("format") != TORCH_FORMAT:
        raise WeightsError(f'{path}: not a dice torch file (expected a dict with "format": '
                           f'"{TORCH_FORMAT}"); write one with `python3 -m dice_torch.convert '
                           'to-torch`')
    for key in ("dice_config", "state_dict"):
        if key not in blob:
            raise WeightsError(f'{path}: lacks "{key}"; write the file with '
                               "`python3 -m dice_torch.convert to-torch`")
    if not isinstance(blob["dice_config"], str):
        raise WeightsError(f'{path}: "dice_config" must be a string (the model config JSON)')
    config = ModelConfig.from_json_text(blob["dice_config"], path)
    check_torch_tensors(blob["state_dict"], path)
    check_tensors(config, blob["state_dict"], path)
    net = DiceNet(config)
    net.load_state_dict(blob["state_dict"], strict=True)
    net.config_text = blob["dice_config"]
    selection = blob.get(SELECTION_KEY)
    if selection is not None and not isinstance(selection, str):
        raise WeightsError(f'{path}: "{SELECTION_KEY}" must be a string (the JSON dice writes)')
    net.selection_text = selection
    return net.to(device).eval()
