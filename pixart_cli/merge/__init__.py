"""The merge stage: blinks -> board observations per press across cameras (entry point :mod:`.stage`)."""
