"""dice weights files ↔ DiceNet (core/model/model_io.cpp, DiceModel's strict tensor checks)."""
import numpy as np
import torch

from . import safetensors_io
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
        values = np.asarray(tensors[name]).reshape(-1)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise WeightsError(f"{source}: tensor {name} holds a non-finite value "
                               f"({values[bad[0]]}) at index {bad[0]}; the weights are corrupt — "
                               "re-run `dice train`")
    for name in sorted(tensors):
        if name not in expected:
            raise WeightsError(f"{source}: unexpected tensor {name} "
                               f"{_shape(tuple(tensors[name].shape))}{advice}")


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


def load_torch_file(path, device="cpu"):
    try:
        blob = torch.load(path, map_location="cpu")
    except Exception as e:  # noqa: BLE001 - every unreadable file gets one line
        raise WeightsError(f"{path}: not a readable torch file ({str(e).splitlines()[0]})") from None
    if not isinstance(blob, dict) or blob.get("format") != TORCH_FORMAT:
        raise WeightsError(f'{path}: not a dice torch file (expected "format": "{TORCH_FORMAT}"); '
                           "write one with python/convert.py to-torch")
    config = ModelConfig.from_json_text(blob["dice_config"], path)
    tensors = {k: v.numpy() for k, v in blob["state_dict"].items()}
    check_tensors(config, tensors, path)
    net = DiceNet(config)
    net.load_state_dict(blob["state_dict"], strict=True)
    net.config_text = blob["dice_config"]
    selection = blob.get(SELECTION_KEY)
    if selection is not None and not isinstance(selection, str):
        raise WeightsError(f'{path}: "{SELECTION_KEY}" must be a string (the JSON dice writes)')
    net.selection_text = selection
    return net.to(device).eval()
