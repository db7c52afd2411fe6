"""``pixart track``: robot poses from the calibrated array (entry points in :mod:`pixart_cli.track.stage`).

Modules: ``filter`` (the per-robot constant-velocity EKF and its assumptions), ``tracker``
(association, static-blob rejection, track start, identification by blink code, fusion, pose
lines), ``stage`` (frames to camera samples, back-projection, replay and live loops, the writer).
"""
