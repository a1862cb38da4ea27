"""Relit renders of trained FluoNeRF models: ``fluonerf-render``, light keyframes and sweeps.

- ``lights``: the grammar of a light specification and its coefficients;
- ``light_interpolation``, ``light_keyframes``: lights between keys, sweeps, lights in camera paths;
- ``light_power``: a light scaled to the viewing light's power; ``light_tracks``: per-frame coefficients;
- ``trajectory``: the render loop (one field evaluation per frame, recomposed for every light);
- ``cli``: the ``fluonerf-render`` command, built on ns-render's own subcommand classes.

Importing this package is cheap (no torch, no nerfstudio).
"""
