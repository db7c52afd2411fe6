"""The solve stage: read a visgeom job, initialise, solve, diagnose, assemble result.json (entry point :mod:`.stage`)."""
