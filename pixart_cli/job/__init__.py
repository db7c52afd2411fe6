"""The job stage: rig + sets -> a visgeom calibration job (entry point :mod:`.stage`)."""
