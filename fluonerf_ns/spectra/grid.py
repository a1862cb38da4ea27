"""The one wavelength grid every spectral quantity of the project lives on.

Excitation of fluorescence reaches into the near-UV, so the grid starts at 300 nm although
cameras only see from 380 nm. Everything is resampled onto it through colour-science.
"""

from __future__ import annotations

import warnings

import colour
import numpy as np

WAVELENGTH_START_NM = 300.0
WAVELENGTH_END_NM = 780.0
WAVELENGTH_STEP_NM = 10.0

SPECTRAL_SHAPE = colour.SpectralShape(WAVELENGTH_START_NM, WAVELENGTH_END_NM, WAVELENGTH_STEP_NM)
WAVELENGTHS_NM = np.asarray(SPECTRAL_SHAPE.wavelengths, dtype=np.float64)
NUM_WAVELENGTHS = len(WAVELENGTHS_NM)


def sd_to_grid(sd: colour.SpectralDistribution, extrapolate: str = "zero") -> np.ndarray:
    """Resample a colour-science spectral distribution onto the project grid.

    Args:
        sd: the distribution (any shape / interval).
        extrapolate: ``"zero"`` outside the measured range (lights, sensitivities) or
            ``"constant"`` (reflectances, which do not vanish outside a measurement range).
    """
    sd = sd.copy()
    if extrapolate == "zero":
        sd.extrapolator_kwargs = {"method": "Constant", "left": 0.0, "right": 0.0}
    elif extrapolate == "constant":
        sd.extrapolator_kwargs = {"method": "Constant"}
    else:
        raise ValueError(f"extrapolate must be 'zero' or 'constant', got {extrapolate!r}")
    with warnings.catch_warnings():
        # colour warns about interpolating non-uniform data; we only sample at grid points.
        warnings.simplefilter("ignore")
        sd.interpolator = colour.LinearInterpolator
        values = sd[WAVELENGTHS_NM]
    return np.asarray(values, dtype=np.float64)


def samples_to_grid(
    wavelength_nm: np.ndarray, values: np.ndarray, extrapolate: str = "zero"
) -> np.ndarray:
    """Resample measured samples (``wavelength_nm`` ascending) onto the project grid."""
    sd = colour.SpectralDistribution(dict(zip(np.asarray(wavelength_nm, float), np.asarray(values, float))))
    return sd_to_grid(sd, extrapolate=extrapolate)


def grid_to_sd(values: np.ndarray, name: str = "spectrum") -> colour.SpectralDistribution:
    """Wrap values on the project grid as a colour-science distribution."""
    return colour.SpectralDistribution(np.asarray(values, float), WAVELENGTHS_NM, name=name)
