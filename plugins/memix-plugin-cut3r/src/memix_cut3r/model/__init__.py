"""A fresh inference implementation of CUT3R (ARCroco3DStereo); knows nothing of memix."""

from .config import NAMED_CONFIGS, Cut3rConfig, get_config
from .model import Cut3rModel, Cut3rState

__all__ = ["NAMED_CONFIGS", "Cut3rConfig", "Cut3rModel", "Cut3rState", "get_config"]
