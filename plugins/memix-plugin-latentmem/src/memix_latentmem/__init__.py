"""memix backbone plugin for the LatentMem model (hook file: :mod:`memix_latentmem.adapter`)."""

__version__ = "0.1.0"
