"""fluonerf_ns: FluoNeRF for nerfstudio — novel views of fluorescent scenes under novel light spectra."""

from fluonerf_ns.utils import checkpoint_compat as _checkpoint_compat

_checkpoint_compat.install()

__version__ = "0.1.0"
