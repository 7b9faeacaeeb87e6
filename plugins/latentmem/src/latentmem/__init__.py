"""LatentMem: a tiny recurrent reconstruction model with a latent-token memory.

``LatentMem(config)(images, memory) -> (StepOutput, new_memory)``; pass ``memory=None`` to
start a stream. See :mod:`latentmem.model`.
"""

from latentmem.config import CONFIGS, LatentMemConfig
from latentmem.image import intrinsics, preprocess, unproject
from latentmem.model import LatentMem, MemoryBlock, ReadoutBlock, StepOutput

__all__ = [
    "CONFIGS",
    "LatentMem",
    "LatentMemConfig",
    "MemoryBlock",
    "ReadoutBlock",
    "StepOutput",
    "intrinsics",
    "preprocess",
    "unproject",
]

__version__ = "0.1.0"
