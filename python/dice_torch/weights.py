"""dice weights files ↔ DiceNet (core/model_io.cpp, DiceModel's strict tensor checks)."""
import numpy as np
import torch

from . import safetensors_io
from .config import ModelConfig
from .model import DiceNet

FORMAT = "dice-model-v1"


class WeightsError(ValueError):
    pass


def param_shapes(config: ModelConfig):
    """{name: shape} of every tensor the config expects (the C++ `param_specs`)."""
    return {k: tuple(v.shape) for k, v in DiceNet(config).state_dict().items()}


def check_tensors(config, tensors, source):
    expected = param_shapes(config)
    hint = "; re-run `dice train` or pass the matching --model"
    for name, shape in expected.items():
        if name not in tensors:
            raise WeightsError(f"{source}: missing tensor '{name}' (expected shape "
                               f"{list(shape)}){hint}")
        got = tuple(tensors[name].shape)
        if got != shape:
            raise WeightsError(f"{source}: tensor '{name}' has shape {list(got)}, expected "
                               f"{list(shape)}{hint}")
        if not np.all(np.isfinite(np.asarray(tensors[name]))):
            raise WeightsError(f"{source}: tensor '{name}' holds a non-finite value{hint}")
    for name in tensors:
        if name not in expected:
            raise WeightsError(f"{source}: unexpected tensor '{name}' (this config does not use "
                               f"it){hint}")


def read_weights(path):
    """(config, {name: float32 ndarray}, config_text) of a dice weights file, checked."""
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
    return config, tensors, metadata["dice_config"]


def load_model(path, device="cpu"):
    """A DiceNet with the file's weights (eval mode). net.config_text keeps the stored JSON so
    saving an unchanged config writes the same bytes."""
    config, tensors, text = read_weights(path)
    net = DiceNet(config)
    net.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in tensors.items()}, strict=True)
    net.config_text = text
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
    safetensors_io.write(path, tensors, {"format": FORMAT, "dice_config": config_json(net)})
