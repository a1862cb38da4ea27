"""The light of every frame of one output (a track): its lights, normalised coefficients and fits."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from fluonerf_ns.render.light_power import Normalization, normalize
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.names import render_label
from fluonerf_ns.lights.spec import Light, fit_coeffs
from fluonerf_ns.spectra.fitting import LightFit


@dataclass
class LightTrack:
    """The light of every frame of one output: what it is, and its coefficients."""

    label: str
    lights: List[Light]
    coeffs: np.ndarray
    """[F, C] coefficients, normalisation applied."""
    fits: List[Optional[LightFit]]

    @property
    def texts(self) -> List[str]:
        return [light.text for light in self.lights]

    def worst_fit(self) -> Tuple[float, Optional[str]]:
        """The largest predicted response error of the track's fits, and the light it belongs to."""
        worst, which = 0.0, None
        for light, fit in zip(self.lights, self.fits):
            if fit is not None:
                error = max(fit.response_error_reflective, fit.response_error_fluorescent)
                if error > worst:
                    worst, which = error, light.text
        return worst, which

    def to_json(self) -> dict:
        return {
            "label": self.label,
            "frames": [
                {"index": index, "light": light.text, "coeffs": [float(v) for v in coeffs]}
                for index, (light, coeffs) in enumerate(zip(self.lights, self.coeffs))
            ],
        }


def make_track(label: str, lights: Sequence[Light], context: LightContext, normalization: Normalization = "none") -> LightTrack:
    """Fit every frame's light (once per distinct light object) and normalise."""
    cache: Dict[int, Tuple[np.ndarray, Optional[LightFit]]] = {}
    coeffs, fits = [], []
    for light in lights:
        if id(light) not in cache:
            raw, fit = fit_coeffs(light, context)
            cache[id(light)] = (normalize(raw, normalization, context), fit)
        value, fit = cache[id(light)]
        coeffs.append(value)
        fits.append(fit)
    array = np.stack(coeffs) if coeffs else np.zeros((0, context.num_primaries))
    return LightTrack(label=label, lights=list(lights), coeffs=array, fits=fits)


def constant_track(light: Light, num_frames: int, context: LightContext, normalization: Normalization = "none",
                   label: Optional[str] = None) -> LightTrack:
    return make_track(label or light.label or render_label(light.text), [light] * num_frames, context, normalization)


def unique_labels(tracks: Sequence[LightTrack]) -> None:
    """Make the tracks' labels distinct (in place) by numbering repeats."""
    seen: Dict[str, int] = {}
    for track in tracks:
        count = seen.get(track.label, 0)
        seen[track.label] = count + 1
        if count:
            track.label = f"{track.label}_{count + 1}"


def write_tracks_json(path: Path, tracks: Sequence[LightTrack], primary_names: Sequence[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"primaries": list(primary_names), "tracks": [track.to_json() for track in tracks]}
    path.write_text(json.dumps(data, indent=1))


def with_label(light: Light, label: Optional[str]) -> Light:
    return replace(light, label=label) if label else light
