"""The plan stage: rig (+ calibration) -> the next presses that most reduce the localisation sigma (entry point :mod:`.stage`)."""
