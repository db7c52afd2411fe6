"""The rig simulator behind ``pixart simulate`` (entry points in :mod:`pixart_cli.simulate.stage`).

Modules: ``options`` (parameters), ``presets`` (bundled rigs), ``poses`` (rotations and visgeom pose
values), ``scene`` (true rig, press schedule, board poses, LED visibility), ``engine`` (per-block
generation of camera samples and CAN frames, faults), ``writers`` (candump / asc / blf output).
"""
