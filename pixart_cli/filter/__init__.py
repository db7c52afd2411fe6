"""The filter stage: capture -> averaged LED blinks per camera (entry point :mod:`.stage`)."""
