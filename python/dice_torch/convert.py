"""Convert between dice weights files and PyTorch files.

    python3 -m dice_torch.convert to-torch MODEL.safetensors MODEL.pt   # dice → torch
    python3 -m dice_torch.convert to-dice  MODEL.pt MODEL.safetensors   # torch → dice
    (or dice-torch-convert to-torch|to-dice SOURCE TARGET, the console script)

MODEL.pt is `torch.save({"format": "dice-torch-v1", "dice_config": JSON text, "state_dict":
{name: tensor}})`; load it with `dice_torch.weights.load_torch_file` or read the state dict into
`dice_torch.DiceNet(ModelConfig.from_json_text(...))`. Both directions check every tensor as the
C++ loader does; a dice file converted there and back is byte-identical.

Inputs are read as dice reads files (docs/pytorch.md, "Files"): regular files only, at most
4 GiB, a .pt file through torch.load(weights_only=True), never code. The output must not be
the input (through links too) and is written atomically. Every refusal is one line on stderr
and exit status 1.
"""
import sys

from . import files, safetensors_io
from .config import ConfigError
from ._cli import program_name
from .weights import WeightsError, load_model, load_torch_file, save_model, save_torch_file


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    prog = program_name("dice_torch.convert")
    if len(argv) != 3 or argv[0] not in ("to-torch", "to-dice"):
        sys.exit("usage:\n" + __doc__.strip().split("\n\n")[1])
    direction, source, target = argv
    try:
        files.refuse_same(target, [("input", source)])
        if direction == "to-torch":
            save_torch_file(load_model(source), target)
        else:
            save_model(load_torch_file(source), target)
    except (WeightsError, ConfigError, safetensors_io.SafetensorsError, files.FileError,
            OSError) as e:
        sys.exit(f"{prog}: {one_line(e)}")
    except Exception as e:  # noqa: BLE001 - whatever a crafted file provokes: one line, no trace
        sys.exit(f"{prog}: {source}: cannot convert ({type(e).__name__}: {one_line(e)})")
    print(f"wrote {target}")


def one_line(e):
    """The message of e on one line, control characters written as escapes, at most 1000 bytes
    (as the C++ errors)."""
    text = str(e) or type(e).__name__
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= 1000 else text[:997] + "..."


if __name__ == "__main__":
    main()
