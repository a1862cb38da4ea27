"""Numbers that reach the model: finite, non-negative, and held by float32 without overflow or denormals."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fluonerf_ns.lights.errors import FluoNeRFDataError


#: float32 limits: a number outside them becomes inf or 0 once it reaches the model
FLOAT32_MAX = float(np.finfo(np.float32).max)
FLOAT32_TINY = float(np.finfo(np.float32).tiny)


def float32_number(value: Any, context: str, what: str) -> float:
    """``value`` as a finite non-negative float that float32 holds (0, or within [1.2e-38, 3.4e38])."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FluoNeRFDataError.at(context, f"{what} must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # a JSON integer with hundreds of digits
        raise FluoNeRFDataError.at(
            context, f"{what} {str(value)[:12]}... ({len(str(value))} digits) is beyond float32's {FLOAT32_MAX:.3g}"
        ) from None
    if not math.isfinite(number):
        raise FluoNeRFDataError.at(context, f"{what} must be finite, got {value!r}")
    if number < 0:
        raise FluoNeRFDataError.at(context, f"{what} must be non-negative, got {value!r}")
    if number > FLOAT32_MAX:
        raise FluoNeRFDataError.at(context, f"{what} {number:.4g} is beyond float32's {FLOAT32_MAX:.3g}")
    if 0 < number < FLOAT32_TINY:
        raise FluoNeRFDataError.at(
            context, f"{what} {number:.4g} is below float32's smallest normal number {FLOAT32_TINY:.3g} (use 0 for off)"
        )
    return number


def check_float32_coeffs(coeffs: np.ndarray, context: str) -> np.ndarray:
    """Coefficients that stay finite and non-denormal in float32 (e.g. after a fit scaled them)."""
    magnitude = np.abs(coeffs)
    if np.any(magnitude > FLOAT32_MAX) or np.any((magnitude > 0) & (magnitude < FLOAT32_TINY)):
        raise FluoNeRFDataError.at(
            context, f"the light's coefficients {coeffs.tolist()} do not fit float32 (|a| in [{FLOAT32_TINY:.3g}, {FLOAT32_MAX:.3g}] or 0)"
        )
    return coeffs
