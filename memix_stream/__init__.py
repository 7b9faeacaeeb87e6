"""memix_stream: MCAP-logged image streams replayed one frame per step."""
