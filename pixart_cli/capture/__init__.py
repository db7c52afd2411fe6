"""Capture internals: the sink (decode, counts, chunks), health, log readers, live sources.

Only light constants live here, so the CLI can offer them as choices without importing the rest.
"""

SLCAN_READERS = ("chunked", "python-can")

