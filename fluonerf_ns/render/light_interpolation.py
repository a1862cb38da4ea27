"""A light between two keys.

Between two keyframes a light is interpolated:

- two lights of the same family of ``lights/families.py`` (``led:<peak>[:<width>]``, ``blackbody:<K>``):
  their named parameters (peak and width, or temperature) and the power factor are interpolated linearly,
  so ``led:380`` -> ``led:700`` sweeps a narrow band across the spectrum rather than cross-fading
  two LEDs;
- two other spectra: the spectra are interpolated linearly;
- otherwise (a coefficient light at either end): the coefficients are interpolated linearly.

Interpolated spectra are then fitted onto the primaries, frame by frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence

import numpy as np

from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.errors import LightSpecError
from fluonerf_ns.lights.spec import Light, fit_coeffs, parametric


def interpolate(a: Light, b: Light, weight: float, context: LightContext) -> Light:
    """The light a fraction ``weight`` of the way from ``a`` to ``b`` (see the module docstring)."""
    if weight <= 0.0:
        return a
    if weight >= 1.0:
        return b
    if a.family is not None and a.family == b.family:
        params = {name: (1 - weight) * a.params[name] + weight * b.params[name] for name in a.params}
        return parametric(a.family, params, (1 - weight) * a.scale + weight * b.scale)
    if a.is_spectral and b.is_spectral:
        return Light(
            text=f"{a.text} -> {b.text} {weight:.0%}",
            spectrum=(1 - weight) * a.spectrum + weight * b.spectrum,
        )
    coeffs = (1 - weight) * fit_coeffs(a, context)[0] + weight * fit_coeffs(b, context)[0]
    return Light(text=f"{a.text} -> {b.text} {weight:.0%}", coeffs=coeffs)


@dataclass(frozen=True)
class LightKey:
    """A light at a position along a path: 0 is the first frame, 1 the end of the path."""

    position: float
    light: Light


def lights_at(keys: Sequence[LightKey], positions: Sequence[float], context: LightContext) -> List[Light]:
    """The light at each position: constant before the first and after the last key, interpolated between."""
    if not keys:
        raise LightSpecError("no light keyframes")
    ordered = sorted(keys, key=lambda key: key.position)  # stable: equal positions keep their order
    where = np.array([key.position for key in ordered])
    lights = []
    for position in positions:
        if position <= where[0]:
            lights.append(ordered[0].light)
            continue
        if position >= where[-1]:
            lights.append(ordered[-1].light)
            continue
        right = int(np.searchsorted(where, position, side="right"))
        left = right - 1
        span = where[right] - where[left]
        weight = 0.0 if span <= 0 else (position - where[left]) / span
        lights.append(interpolate(ordered[left].light, ordered[right].light, float(weight), context))
    return lights
