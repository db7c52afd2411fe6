"""The localize stage: back-project LED blinks with a calibration (entry point :mod:`.stage`)."""
