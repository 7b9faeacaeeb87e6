"""Example memix plugin adding the ``last_layers`` write-back mode."""
