"""Small helpers below every layer: torch checkpoint allowlist (``checkpoint_compat``), an ``ffmpeg`` for
video writing and an MP4 reader (``ffmpeg``). Standard library and torch/numpy only."""
