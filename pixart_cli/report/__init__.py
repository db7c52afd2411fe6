"""Pieces of ``pixart report``: plots (:mod:`.plots`) and rig geometry (:mod:`.footprint`)."""
