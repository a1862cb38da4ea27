"""Small helpers below every layer: torch checkpoint allowlist (``checkpoint_compat``), an ``ffmpeg`` for
video writing and an MP4 reader (``ffmpeg``), run records and their provenance (``records``, ``provenance``:
what ``fluonerf-results`` and every measuring command share). Standard library and torch/numpy only."""
