""""Same power as the viewing light": one meaning for the viewer's panel and ``fluonerf-render``.

A light's coefficients a (one per primary) are scaled by one factor so that the light matches the
viewing light w (the data set's white, or 1/C each without one). What is matched:

``radiant`` (what "same power" means, the default)
    the radiant power of the light the primaries make, Σ_λ Σ_c a_c P_c(λ) = Σ_c a_c p_c with p_c the
    power of primary c summed over the wavelength grid; without primary spectra every primary
    counts as unit power (then it is the coefficient sum). It is a property of the light alone:
    the power a lamp delivers to the scene, and what excites fluorescence. It does not depend on
    the camera, so a UV or deep-red LED, which the camera barely sees, keeps a finite scale and
    its fluorescence shows at its true strength relative to the white light.
``white``
    the camera's summed response (R+G+B) to a white reflector under the light (needs spectra).
    It keeps a sweep's *apparent* brightness steady, but the factor diverges for lights the camera
    hardly sees (a 365 nm LED is boosted until its fluorescence saturates), and it changes with the
    camera model: an explicit option, not the meaning of "same power".
``sum``
    the coefficient sum (ignores the primaries' spectra).
``none``
    no scaling: the light as given.

A light with no power under the chosen measure (all coefficients 0) is left as it is.
"""

from __future__ import annotations

from typing import Literal, Optional, Sequence

import numpy as np

PowerNormalization = Literal["none", "radiant", "sum", "white"]
"""What is matched to the viewing light: radiant power, coefficient sum, white camera response, or nothing."""

SAME_POWER: PowerNormalization = "radiant"
"""The meaning of "same power as the viewing light" (the viewer's checkbox)."""


class PowerNormalizationError(ValueError):
    """A normalisation that cannot be computed for these primaries (an unknown mode, 'white' without spectra)."""


def primary_powers(primary_spectra: Optional[np.ndarray], num_primaries: int) -> np.ndarray:
    """Radiant power of each primary, [C]: its spectrum summed over the grid; 1 each without spectra."""
    if primary_spectra is None:
        return np.ones(num_primaries)
    return np.asarray(primary_spectra, np.float64).sum(axis=1)


def white_response(coeffs: np.ndarray, primary_spectra: np.ndarray, camera=None) -> float:
    """Summed camera response (R+G+B) of a white reflector under the light ``coeffs`` of the primaries."""
    from fluonerf_ns.spectra.camera import DEFAULT_CAMERA, camera_response, camera_sensitivities

    spectrum = np.asarray(coeffs, np.float64) @ np.asarray(primary_spectra, np.float64)
    return float(np.sum(camera_response(spectrum, camera_sensitivities(camera or DEFAULT_CAMERA))))


def light_power(coeffs: np.ndarray, mode: PowerNormalization, primary_spectra: Optional[np.ndarray], camera=None) -> float:
    """The light's power under ``mode`` (not 'none')."""
    coeffs = np.asarray(coeffs, np.float64)
    if mode == "radiant":
        return float(coeffs @ primary_powers(primary_spectra, coeffs.shape[-1]))
    if mode == "sum":
        return float(np.sum(coeffs))
    if mode == "white":
        if primary_spectra is None:
            raise PowerNormalizationError("'white' power normalisation needs the primaries' spectra")
        return white_response(coeffs, primary_spectra, camera)
    raise PowerNormalizationError(f"unknown power normalisation {mode!r}: use none, radiant, sum or white")


def same_power_scale(
    coeffs: np.ndarray,
    viewing_coeffs: Sequence[float],
    primary_spectra: Optional[np.ndarray] = None,
    mode: PowerNormalization = SAME_POWER,
    camera=None,
) -> float:
    """The factor that gives the light ``coeffs`` the viewing light's power under ``mode`` (1 if either has none)."""
    if mode == "none":
        return 1.0
    power = light_power(coeffs, mode, primary_spectra, camera)
    reference = light_power(np.asarray(viewing_coeffs, np.float64), mode, primary_spectra, camera)
    return reference / power if power > 0 and reference > 0 else 1.0


def same_power(
    coeffs: np.ndarray,
    viewing_coeffs: Sequence[float],
    primary_spectra: Optional[np.ndarray] = None,
    mode: PowerNormalization = SAME_POWER,
    camera=None,
) -> np.ndarray:
    """The light ``coeffs`` [C] scaled to the viewing light's power (``same_power_scale``)."""
    coeffs = np.asarray(coeffs, np.float64)
    return coeffs * same_power_scale(coeffs, viewing_coeffs, primary_spectra, mode, camera)
