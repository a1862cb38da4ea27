"""A light scaled to the viewing light's power (``--light-normalization``)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from fluonerf_ns.render.lights import LightContext, LightSpecError

Normalization = Literal["none", "sum", "white"]
"""How a light is scaled to the viewing light's power: not, by coefficient sum, or by white camera response."""



def white_response(coeffs: np.ndarray, context: LightContext) -> float:
    """Summed camera response (R+G+B) of a white reflector under the light ``coeffs`` of the primaries."""
    from fluonerf_ns.spectra.camera import DEFAULT_CAMERA, camera_response, camera_sensitivities

    camera = context.fit_config.camera if context.fit_config is not None else DEFAULT_CAMERA
    spectrum = np.asarray(coeffs, np.float64) @ context.primary_spectra
    return float(np.sum(camera_response(spectrum, camera_sensitivities(camera))))


def normalize(coeffs: np.ndarray, mode: Normalization, context: LightContext) -> np.ndarray:
    """Scale a light to the viewing light's power: 'sum' of coefficients, or 'white' camera response."""
    if mode == "none":
        return coeffs
    reference = context.viewing_coeffs if context.viewing_coeffs is not None else np.full(context.num_primaries, 1.0 / context.num_primaries)
    if mode == "sum":
        total = float(np.sum(coeffs))
        return coeffs * (float(np.sum(reference)) / total) if total > 0 else coeffs
    if mode == "white":
        if context.primary_spectra is None:
            raise LightSpecError("--light-normalization white needs the model's primary spectra; use 'sum'")
        response = white_response(coeffs, context)
        return coeffs * (white_response(reference, context) / response) if response > 0 else coeffs
    raise LightSpecError(f"unknown light normalization {mode!r}: use none, sum or white")
