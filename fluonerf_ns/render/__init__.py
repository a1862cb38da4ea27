"""Relit renders of trained FluoNeRF models: ``fluonerf-render``, light keyframes and sweeps.

- ``lights``: light specifications, light keyframes and their interpolation into per-frame coefficients;
- ``trajectory``: the render loop (one field evaluation per frame, recomposed for every light);
- ``cli``: the ``fluonerf-render`` command, built on ns-render's own subcommand classes.

Importing this package is cheap (no torch, no nerfstudio).
"""
