"""Capture internals: the sink (decode, counts, chunks), health, log readers, live sources."""
