"""A labelled contact sheet: one view under a few lights, with and without fluorescence.

Camera RGB is white-balanced to the rig's white (per-channel gains taking a white reflector
under it to its camera colour under D65, the same gains for every panel so coloured lights
look coloured), mapped to linear sRGB by a 3 × 3 colour-correction matrix fitted (least
squares) on the 24 colour-checker patches under D65, then sRGB-encoded. Each light's pair of panels
shares one gain (the full render's 99.5th percentile to 0.9, at most ``max_relative_gain``
times the first light's gain so that a near-black render stays black), so the row without
fluorescence shows how much of the brightness is fluorescence.
"""

from __future__ import annotations

import functools
import warnings
from pathlib import Path
from typing import List, Sequence, Tuple

import colour
import cv2
import numpy as np

from fluonerf_ns.materials.reflectance import colour_checker_names, colour_checker_reflectance
from fluonerf_ns.spectra.camera import camera_response
from fluonerf_ns.spectra.grid import grid_to_sd
from fluonerf_ns.spectra.lights import named_light
from fluonerf_ns.spectra.srgb import linear_to_srgb
from fluonerf_ns.synth.render import ViewRender


@functools.lru_cache(maxsize=4)
def _correction_matrix_cached(sensitivities_bytes: bytes, shape: Tuple[int, int]) -> np.ndarray:
    sensitivities = np.frombuffer(sensitivities_bytes, np.float64).reshape(shape)
    d65 = named_light("D65")
    camera_rgb, target = [], []
    for patch in colour_checker_names():
        reflectance = colour_checker_reflectance(patch)
        camera_rgb.append(camera_response(reflectance * d65, sensitivities))
        with warnings.catch_warnings():
            # colour aligns our 300..780 nm grid to the CMFs' range, and says so
            warnings.simplefilter("ignore")
            xyz = colour.sd_to_XYZ(grid_to_sd(reflectance), illuminant=grid_to_sd(d65)) / 100.0
        target.append(colour.XYZ_to_RGB(xyz, "sRGB", apply_cctf_encoding=False))
    camera_rgb, target = np.asarray(camera_rgb), np.asarray(target)
    return np.linalg.lstsq(camera_rgb, target, rcond=None)[0]


def camera_to_srgb_matrix(sensitivities: np.ndarray) -> np.ndarray:
    """[3, 3] M with linear sRGB ≈ camera RGB @ M (white under D65 maps to about 1)."""
    sensitivities = np.ascontiguousarray(sensitivities, np.float64)
    return _correction_matrix_cached(sensitivities.tobytes(), sensitivities.shape)


def _label(panel: np.ndarray, text: str) -> np.ndarray:
    bar_height = max(18, panel.shape[0] // 12)
    bar = np.zeros((bar_height, panel.shape[1], 3), np.uint8)
    scale = bar_height / 36.0
    cv2.putText(bar, text, (4, int(bar_height * 0.72)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([bar, panel], axis=0)


def contact_sheet(
    view: ViewRender,
    lights: Sequence[Tuple[str, np.ndarray, str]],
    sensitivities: np.ndarray,
    path: Path,
    white_spectrum: np.ndarray = None,
    min_panel_size: int = 224,
    fluorescent_mask: bool = True,
    max_relative_gain: float = 100.0,
) -> Path:
    """Write the sheet: one column per (label, spectrum, emitter set), rows 'full' and 'no fluorescence'.

    ``white_spectrum``: the light the sheet is white-balanced to (default D65, i.e. none).
    """
    matrix = camera_to_srgb_matrix(sensitivities)
    if white_spectrum is not None:
        gains = camera_response(named_light("D65"), sensitivities) / camera_response(white_spectrum, sensitivities)
        matrix = gains[:, None] * matrix
    height, width = view.depth.shape
    zoom = max(1, int(np.ceil(min_panel_size / max(height, width))))

    def to_panel(linear_camera: np.ndarray, gain: float) -> np.ndarray:
        srgb = linear_to_srgb((linear_camera * gain) @ matrix)
        rgb8 = np.round(srgb * 255).astype(np.uint8)
        rgb8 = cv2.resize(rgb8, (width * zoom, height * zoom), interpolation=cv2.INTER_NEAREST)
        return rgb8

    columns: List[np.ndarray] = []
    first_gain = None
    for label, spectrum, emitters in lights:
        full = view.image(spectrum, emitters)
        reflective = view.image(spectrum, emitters, fluorescence=False)
        scale = float(np.percentile((full @ matrix).max(axis=-1), 99.5))
        gain = 0.9 / scale if scale > 0 else 1.0
        if first_gain is None:
            first_gain = gain
        gain = min(gain, max_relative_gain * first_gain)
        top = _label(to_panel(full, gain), f"{label} (x{gain:.3g})")
        bottom = _label(to_panel(reflective, gain), f"{label}, no fluorescence")
        columns.append(np.concatenate([top, bottom], axis=0))
    if fluorescent_mask:
        mask = (np.clip(view.fluorescent_fraction, 0, 1) * 255).astype(np.uint8)
        mask = cv2.resize(np.repeat(mask[..., None], 3, axis=2), (width * zoom, height * zoom), interpolation=cv2.INTER_NEAREST)
        blank = np.zeros_like(mask)
        columns.append(np.concatenate([_label(mask, "fluorescent area"), _label(blank, "")], axis=0))
    sheet = np.concatenate([np.pad(c, ((0, 0), (0, 4), (0, 0))) for c in columns], axis=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), sheet[..., ::-1]):
        raise OSError(f"{path}: could not write the contact sheet")
    return path
