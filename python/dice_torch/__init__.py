"""dice_torch: the DICE network of the dice C++ tool as PyTorch modules, reading and writing
dice weights files (docs/pytorch.md)."""
from .config import ModelConfig  # noqa: F401
from .model import DiceNet  # noqa: F401
from .weights import load_model, save_model, read_weights  # noqa: F401
