"""One thin click command per stage; shared option bundles live in :mod:`.common`."""
