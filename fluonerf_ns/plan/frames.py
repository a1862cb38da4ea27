"""Split N frames among the chosen primaries, from the camera's response to each.

A primary's *signal* is the brightest camera channel of a white reflector under it (the primary at
its spectrum's scale), or of the brightest of the given materials when that is larger (a UV LED is
seen mostly through the fluorescence it excites). Relative to the brightest primary:

- a dim primary gets a longer exposure, 1 / relative signal, capped at ``max_relative_exposure``
  (motion blur, dark current and the shutter limit how long one frame can be);
- what the cap leaves (the remaining deficit d = 1 / (relative signal × exposure)) is made up with
  more frames: the noise of an average of n shot-noise-limited frames falls as 1/√n, so n ∝ d
  equalises the signal-to-noise ratio; capped at ``max_frame_ratio`` times an even share so the
  brighter primaries keep enough viewpoints;
- every primary gets at least ``min_frames`` frames.

The frames are then interleaved (stride scheduling) so each primary's viewpoints spread over the
capture, as in the paper's protocol of one primary per viewpoint, cycling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from fluonerf_ns.spectra.camera import camera_response
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM

#: a primary whose spectrum is centred below this is a UV primary
UV_EDGE_NM = 400.0
#: a primary below this fraction of the brightest primary's signal is dim
DIM_FRACTION = 0.25


@dataclass
class FramePlan:
    """Frames and exposure of one primary."""

    name: str
    centre_nm: float
    """Power-weighted mean wavelength of the primary's spectrum."""
    relative_signal: float
    """Signal relative to the brightest chosen primary (1 for it)."""
    relative_exposure: float
    """Suggested exposure relative to the brightest primary's."""
    frames: int
    note: str


def primary_signals(spectra: np.ndarray, sensitivities: np.ndarray, transfers: Optional[np.ndarray] = None) -> np.ndarray:
    """[K] brightest camera channel of a white reflector, or of the brightest material, under each primary."""
    signals = camera_response(spectra, sensitivities).max(axis=-1)
    if transfers is not None and len(transfers):
        signals = np.maximum(signals, np.einsum("mkn,cn->cmk", transfers, spectra).max(axis=(1, 2)))
    return signals


def _apportion(weights: np.ndarray, total: int, minimum: int) -> np.ndarray:
    """Integers ≥ ``minimum`` summing to ``total``, proportional to ``weights`` (largest remainder)."""
    count = len(weights)
    spare = total - minimum * count
    shares = weights / weights.sum() * spare
    frames = np.floor(shares).astype(int)
    order = np.argsort(-(shares - frames), kind="stable")
    frames[order[: spare - frames.sum()]] += 1
    return frames + minimum


def split_frames(
    names: List[str],
    spectra: np.ndarray,
    sensitivities: np.ndarray,
    num_frames: int,
    transfers: Optional[np.ndarray] = None,
    max_relative_exposure: float = 8.0,
    max_frame_ratio: float = 3.0,
    min_frames: int = 1,
) -> List[FramePlan]:
    """The frame plan of each primary (see the module docstring)."""
    count = len(names)
    if num_frames < min_frames * count:
        raise ValueError(f"{num_frames} frames cannot give each of {count} primaries {min_frames} frame(s)")
    signals = primary_signals(spectra, sensitivities, transfers)
    if np.any(signals <= 0):
        dark = [n for n, s in zip(names, signals) if s <= 0]
        raise ValueError(f"the camera records nothing under {', '.join(dark)}: drop them from the candidates")
    relative = signals / signals.max()
    exposure = np.minimum(1.0 / relative, max_relative_exposure)
    deficit = 1.0 / (relative * exposure)
    frames = _apportion(np.minimum(deficit, max_frame_ratio), num_frames, min_frames)
    plans = []
    for i, name in enumerate(names):
        centre = float(spectra[i] @ WAVELENGTHS_NM / spectra[i].sum())
        notes = []
        if centre < UV_EDGE_NM:
            notes.append("UV: the camera sees little of it directly (fluorescence)")
        if relative[i] < DIM_FRACTION:
            notes.append(f"dim: {100 * relative[i]:.2g}% of the brightest primary's signal, exposure x{exposure[i]:.3g}")
        if deficit[i] > 1.0 + 1e-9:
            notes.append(f"exposure capped at x{max_relative_exposure:g}: more frames make up the remaining x{deficit[i]:.3g}")
        plans.append(FramePlan(name, centre, float(relative[i]), float(exposure[i]), int(frames[i]), "; ".join(notes)))
    return plans


def frame_order(plans: List[FramePlan]) -> List[int]:
    """Primary index of each frame in capture order, each primary's frames spread evenly."""
    slots = [((k + 0.5) / plan.frames, index) for index, plan in enumerate(plans) for k in range(plan.frames)]
    return [index for _, index in sorted(slots)]
