"""fluonerf_ns: FluoNeRF for nerfstudio — novel views of fluorescent scenes under novel light spectra."""

from fluonerf_ns.render import ffmpeg as _ffmpeg
from fluonerf_ns.utils import checkpoint_compat as _checkpoint_compat

_checkpoint_compat.install()

# ns-render refuses to start without an ffmpeg on PATH; the imageio-ffmpeg wheel ships one.
try:
    _ffmpeg.ensure_ffmpeg_on_path()
except RuntimeError:
    pass

__version__ = "0.1.0"
