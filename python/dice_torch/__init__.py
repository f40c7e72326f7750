"""dice_torch: the DICE network of the dice C++ tool as PyTorch modules, reading and writing
dice weights files (docs/pytorch.md)."""
from .config import ModelConfig
from .model import DiceNet
from .weights import load_model, read_weights, save_model

__all__ = ["ModelConfig", "DiceNet", "load_model", "read_weights", "save_model"]
