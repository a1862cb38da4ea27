"""A render's lights scaled to the viewing light's power (``--light-normalization``).

What "same power" means lives in ``fluonerf_ns.lights.power`` (shared with the viewer's panel);
this module applies it with a model's ``LightContext`` and reports problems as ``LightSpecError``.
"""

from __future__ import annotations

import numpy as np

from fluonerf_ns.lights.power import PowerNormalization, PowerNormalizationError, same_power
from fluonerf_ns.lights.power import white_response as _white_response
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.errors import LightSpecError

Normalization = PowerNormalization
"""How a light is scaled to the viewing light's power: none, radiant (the viewer's "same power"), sum or white."""


def white_response(coeffs: np.ndarray, context: LightContext) -> float:
    """Summed camera response (R+G+B) of a white reflector under the light ``coeffs`` of the primaries."""
    return _white_response(coeffs, context.primary_spectra, context.camera)


def normalize(coeffs: np.ndarray, mode: Normalization, context: LightContext) -> np.ndarray:
    """Scale a light to the viewing light's power (``fluonerf_ns.lights.power``)."""
    if mode == "white" and context.primary_spectra is None:
        raise LightSpecError("--light-normalization white needs the model's primary spectra; use 'radiant' or 'sum'")
    try:
        return same_power(coeffs, context.reference_coeffs, context.primary_spectra, mode, context.camera)
    except PowerNormalizationError as error:
        raise LightSpecError(f"--light-normalization: {error}") from None
