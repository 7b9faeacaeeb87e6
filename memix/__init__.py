"""memix: inference-time state-update policies for recurrent streaming 3D reconstruction."""

__version__ = "0.1.0"
