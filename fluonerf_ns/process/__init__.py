"""From photographs to a fluonerf data set (``fluonerf-process``).

- ``images``: reading captures as linear camera values (16-bit PNG, TIFF, 8-bit sRGB, camera RAW),
  encoding and linearity checks, saturation, grey copies for structure from motion;
- ``sfm``: poses by pycolmap (feature extraction on grey copies, matching, incremental mapping);
- ``poses``: COLMAP → nerfstudio conversion, Umeyama similarity alignment, pose errors;
- ``calibration``: display captures (C = 3): per-frame light coefficients from a reflective patch;
- ``lightstage``: light-stage captures (C > 3): sync CSV and spectrometer CSV;
- ``pipeline``: the whole run, writing transforms.json and a report; ``cli``: the tyro commands;
- ``synthetic``: photo-like captures rendered by the spectral generator, with ground truth, for tests.

Modules that import pycolmap import numpy and Pillow first (see docs/real_captures.md).
"""
