"""Example memix plugin adding the ``state_delta`` score."""
