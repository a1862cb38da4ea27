"""fluonerf_ns: FluoNeRF for nerfstudio — novel views of fluorescent scenes under novel light spectra.

Importing the package (nerfstudio imports every installed plugin on every ``ns-*`` command) changes
nothing outside it: the torch checkpoint allowlist is registered when a FluoNeRF model is built
(``fluonerf_ns.models.lighting``), and an ``ffmpeg`` is put on PATH when a trained FluoNeRF model is
loaded or a video is written (``fluonerf_ns.utils.ffmpeg``).
"""

__version__ = "0.1.0"
