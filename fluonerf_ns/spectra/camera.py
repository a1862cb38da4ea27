"""Camera spectral sensitivities from colour-science, on the project grid."""

from __future__ import annotations

import colour
import numpy as np

from fluonerf_ns.spectra.grid import WAVELENGTHS_NM, sd_to_grid

DEFAULT_CAMERA = "Nikon 5100 (NPL)"


def camera_sensitivities(name: str = DEFAULT_CAMERA) -> np.ndarray:
    """RGB sensitivities of a camera colour-science ships, shape [3, N], zero outside its range.

    Negative lobes of measured curves are clipped (a sensor does not subtract light). Scaled so
    that the largest value is 1.
    """
    if name not in colour.MSDS_CAMERA_SENSITIVITIES:
        known = ", ".join(sorted(colour.MSDS_CAMERA_SENSITIVITIES.keys()))
        raise ValueError(f"unknown camera {name!r}; colour-science ships: {known}")
    msds = colour.MSDS_CAMERA_SENSITIVITIES[name]
    channels = [sd_to_grid(colour.SpectralDistribution(msds.signals[label])) for label in msds.labels]
    sensitivities = np.clip(np.stack(channels), 0.0, None)
    return sensitivities / sensitivities.max()


def camera_response(spectra: np.ndarray, sensitivities: np.ndarray) -> np.ndarray:
    """RGB response to spectra seen directly (e.g. a white reflector under a light): [..., 3]."""
    step_nm = WAVELENGTHS_NM[1] - WAVELENGTHS_NM[0]
    return np.asarray(spectra, float) @ sensitivities.T * step_nm
