"""dice_torch: the DICE network of the dice C++ tool as PyTorch modules, reading and writing
dice weights files (docs/pytorch.md)."""
# The release, the same as `dice --version`; python/pyproject.toml reads it from here.
__version__ = "0.9.0"

from .config import ModelConfig  # noqa: E402
from .model import DiceNet  # noqa: E402
from .weights import load_model, read_weights, save_model  # noqa: E402

__all__ = ["__version__", "ModelConfig", "DiceNet", "load_model", "read_weights", "save_model"]
