"""Calibration pieces of the solve stage: job reading, images, initialisation, diagnosis."""
