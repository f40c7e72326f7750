#!/usr/bin/env python3
"""Convert between dice weights files and PyTorch files.

    python/convert.py to-torch MODEL.safetensors MODEL.pt   # dice → torch
    python/convert.py to-dice  MODEL.pt MODEL.safetensors   # torch → dice

MODEL.pt is `torch.save({"format": "dice-torch-v1", "dice_config": JSON text, "state_dict":
{name: tensor}})`; load it with `dice_torch.weights.load_torch_file` or read the state dict into
`dice_torch.DiceNet(ModelConfig.from_json_text(...))`. Both directions check every tensor as the
C++ loader does; a dice file converted there and back is byte-identical.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from dice_torch import safetensors_io  # noqa: E402
from dice_torch.config import ConfigError  # noqa: E402
from dice_torch.weights import (WeightsError, load_model, load_torch_file, save_model,  # noqa: E402
                                save_torch_file)


def main(argv):
    if len(argv) != 3 or argv[0] not in ("to-torch", "to-dice"):
        sys.exit(__doc__.strip().split("\n\n")[1])
    direction, source, target = argv
    try:
        if direction == "to-torch":
            save_torch_file(load_model(source), target)
        else:
            save_model(load_torch_file(source), target)
    except (WeightsError, ConfigError, safetensors_io.SafetensorsError, OSError) as e:
        sys.exit(f"convert.py: {e}")
    print(f"wrote {target}")


if __name__ == "__main__":
    main(sys.argv[1:])
