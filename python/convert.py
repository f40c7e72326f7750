#!/usr/bin/env python3
"""Convert between dice weights files and PyTorch files.

    python/convert.py to-torch MODEL.safetensors MODEL.pt   # dice → torch
    python/convert.py to-dice  MODEL.pt MODEL.safetensors   # torch → dice

MODEL.pt is `torch.save({"format": "dice-torch-v1", "dice_config": JSON text, "state_dict":
{name: tensor}})`; load it with `dice_torch.weights.load_torch_file` or read the state dict into
`dice_torch.DiceNet(ModelConfig.from_json_text(...))`. Both directions check every tensor as the
C++ loader does; a dice file converted there and back is byte-identical.

Inputs are read as dice reads files (docs/pytorch.md, "Files"): regular files only, at most
4 GiB, a .pt file through torch.load(weights_only=True), never code. The output must not be
the input (through links too) and is written atomically. Every refusal is one line on stderr
and exit status 1.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from dice_torch import files, safetensors_io  # noqa: E402
from dice_torch.config import ConfigError  # noqa: E402
from dice_torch.weights import (WeightsError, load_model, load_torch_file, save_model,  # noqa: E402
                                save_torch_file)


def main(argv):
    if len(argv) != 3 or argv[0] not in ("to-torch", "to-dice"):
        sys.exit(__doc__.strip().split("\n\n")[1])
    direction, source, target = argv
    try:
        files.refuse_same(target, [("input", source)])
        if direction == "to-torch":
            save_torch_file(load_model(source), target)
        else:
            save_model(load_torch_file(source), target)
    except (WeightsError, ConfigError, safetensors_io.SafetensorsError, files.FileError,
            OSError) as e:
        sys.exit(f"convert.py: {one_line(e)}")
    except Exception as e:  # noqa: BLE001 - whatever a crafted file provokes: one line, no trace
        sys.exit(f"convert.py: {source}: cannot convert ({type(e).__name__}: {one_line(e)})")
    print(f"wrote {target}")


def one_line(e):
    """The message of e on one line, control characters written as escapes, at most 1000 bytes
    (as the C++ errors)."""
    text = str(e) or type(e).__name__
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= 1000 else text[:997] + "..."


if __name__ == "__main__":
    main(sys.argv[1:])
