"""How the package's commands (dice_torch.convert, dice_torch.train) name themselves."""
import os
import sys


def program_name(module):
    """The name a command's messages start with: the console script's when started as one
    (`dice-torch-convert`), else the module's (`dice_torch.convert`, run as
    `python3 -m dice_torch.convert`, also under `torchrun -m`)."""
    argv0 = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return argv0 if argv0.startswith("dice-torch-") else module


def usage_name(module):
    """The command as a usage line writes it: `dice-torch-train`, or
    `python3 -m dice_torch.train`."""
    name = program_name(module)
    return name if name != module else f"python3 -m {module}"
