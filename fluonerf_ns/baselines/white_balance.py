"""White balance, the relighting of W-NeRF: per-channel gains set by the light's colour on a white reflector.

A W-NeRF renders the scene under the white training light W, image I_W. For a novel light L its
prediction is ``g ⊙ I_W`` with, per camera channel k,

    g_k = r_k(L) / r_k(W),      r_k(S) = Σ_λ S_k(λ) S(λ) Δλ

the camera response of a perfect white reflector under each light (``camera_response``). The gains
are exact for a spectrally flat reflector and for a narrow-band camera; not for fluorescence.

White balance is a linear combination of the three channel images of I_W, so W-NeRF fits the
fluonerf machinery with three *channel primaries* (I_W's R, G and B channels alone) and each
frame's gains as their coefficients: ``translate_to_channel_primaries`` rewrites a data set that
way, and ``superposition.compose`` then applies the gains.

The camera is the data set's, looked up in this order: the dataparser's ``camera`` option, the
transforms file's ``light_fit.camera``, ``scene.json``'s ``camera.sensitivities`` (written by
fluonerf-synth), else ``fluonerf_ns.spectra.camera.DEFAULT_CAMERA`` (with a warning).
"""

from __future__ import annotations

import copy
import json
from collections import Counter
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from nerfstudio.utils.rich_utils import CONSOLE

from fluonerf_ns.lights.context import LightContext, load_primary_spectra
from fluonerf_ns.lights.errors import FluoNeRFDataError, where
from fluonerf_ns.lights.spec import light_spectrum, parse_light
from fluonerf_ns.spectra.camera import DEFAULT_CAMERA, camera_response, camera_sensitivities

CHANNELS = ("R", "G", "B")


def channel_primary_names(prefix: str = "white") -> List[str]:
    """Names of the three channel primaries of a white-light image."""
    return [f"{prefix}_{k}" for k in CHANNELS]


def white_balance_gains(spectrum: np.ndarray, white_spectrum: np.ndarray, sensitivities: np.ndarray) -> np.ndarray:
    """Gains [3] (or [..., 3]) that turn an image under ``white_spectrum`` into one under ``spectrum``."""
    white = camera_response(white_spectrum, sensitivities)
    if np.any(white <= 0):
        raise ValueError(f"the white light gives no response in camera channel(s) {np.flatnonzero(white <= 0).tolist()}")
    return camera_response(spectrum, sensitivities) / white


def dataset_camera(meta: dict, data_dir: Path, override: Optional[str] = None) -> Tuple[str, str]:
    """(camera name, where it came from) for a data set; see the module docstring for the order."""
    if override:
        return override, "dataparser option 'camera'"
    light_fit = meta.get("light_fit")
    if isinstance(light_fit, dict) and light_fit.get("camera"):
        return str(light_fit["camera"]), "transforms light_fit.camera"
    scene_file = Path(data_dir) / "scene.json"
    if scene_file.is_file():
        try:
            name = json.loads(scene_file.read_text())["camera"]["sensitivities"]
            return str(name), "scene.json camera.sensitivities"
        except (ValueError, KeyError, TypeError):
            pass
    return DEFAULT_CAMERA, "default camera (the data set names none)"


def frame_spectrum(
    light: Any, primaries: Sequence[str], primary_spectra: Optional[np.ndarray], data_dir: Path, context: str
) -> np.ndarray:
    """The spectrum of any light entry of docs/data_format.md (coefficients need ``primary_spectra``)."""
    lights = LightContext(tuple(primaries), primary_spectra)
    parsed = parse_light(light, lights, data_dir, context, grammar="dataset", needs_fit=False)
    return light_spectrum(parsed, lights, context)


def translate_to_channel_primaries(
    meta: dict,
    data_dir: Path,
    transforms_file: Path,
    camera: Optional[str] = None,
    white_light: Optional[str] = None,
) -> Tuple[dict, Dict[str, Any]]:
    """Rewrite a transforms.json for W-NeRF: three channel primaries, each frame's light its gains.

    The white reference is ``white_light`` (a named light) if given, else the top-level
    ``white_light`` entry, else the mean spectrum of the training frames' lights. Returns the
    rewritten transforms (for ``parse_lights``) and a summary of the white balance.
    """
    data_dir = Path(data_dir)
    primaries = meta.get("primaries")
    context = where(transforms_file, None, "primaries")
    if not isinstance(primaries, list) or not primaries or not all(isinstance(p, str) and p for p in primaries):
        raise FluoNeRFDataError.at(context, f"expected a non-empty list of primary light names, got {primaries!r}")
    primary_spectra = load_primary_spectra(meta, primaries, data_dir, transforms_file)
    camera_name, camera_source = dataset_camera(meta, data_dir, camera)
    if camera_source.startswith("default"):
        CONSOLE.log(f"[yellow]W-NeRF: {transforms_file} names no camera; white balance uses {camera_name!r}")
    try:
        sensitivities = camera_sensitivities(camera_name)
    except ValueError as error:
        raise FluoNeRFDataError.at(transforms_file, f"camera of the white balance: {error}") from None

    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise FluoNeRFDataError.at(where(transforms_file, None, "frames"), "expected a non-empty list")
    spectra: List[np.ndarray] = []
    names: List[str] = []
    for index, frame in enumerate(frames):
        file_path = frame.get("file_path") if isinstance(frame, dict) else None
        if not isinstance(frame, dict) or "light" not in frame:
            raise FluoNeRFDataError.at(where(transforms_file, index, "light", file_path), "missing")
        light = frame["light"]
        spectra.append(frame_spectrum(light, primaries, primary_spectra, data_dir, where(transforms_file, index, "light", file_path)))
        names.append(frame.get("light_name") or (light if isinstance(light, str) else "custom"))

    train_files = set(meta.get("train_filenames") or [])
    train = [i for i, f in enumerate(frames) if not train_files or f.get("file_path") in train_files]
    if white_light:
        white_where = "dataparser option white_light"
        white_context = LightContext(tuple(primaries), primary_spectra)
        white = light_spectrum(parse_light(white_light, white_context, where=white_where, needs_fit=False), white_context, white_where)
        white_name = white_light
    elif "white_light" in meta:
        white = frame_spectrum(meta["white_light"], primaries, primary_spectra, data_dir, where(transforms_file, None, "white_light"))
        white_name = meta["white_light"] if isinstance(meta["white_light"], str) else "white_light"
    else:
        white = np.mean([spectra[i] for i in train], axis=0)
        white_name = Counter(names[i] for i in train).most_common(1)[0][0]
    try:
        white_rgb = camera_response(white, sensitivities)
        gains = [white_balance_gains(s, white, sensitivities) for s in spectra]
    except ValueError as error:
        raise FluoNeRFDataError.at(transforms_file, f"white reference {white_name!r}: {error}") from None
    # a training frame whose light is not a multiple of the white makes white balance approximate
    unit_white = white / np.linalg.norm(white)
    for i in train:
        norm = np.linalg.norm(spectra[i])
        if norm > 0 and np.linalg.norm(spectra[i] / norm - unit_white) > 1e-3:
            CONSOLE.log(
                f"[yellow]W-NeRF: training frame {i} ({frames[i].get('file_path')}) is not under the white light "
                f"{white_name!r}; its gains are only a white-balance approximation"
            )
            break

    def light_gains(entry, field_name: str) -> List[float]:
        spectrum = frame_spectrum(entry, primaries, primary_spectra, data_dir, where(transforms_file, None, field_name))
        return white_balance_gains(spectrum, white, sensitivities).tolist()

    translated = copy.deepcopy(meta)
    translated["primaries"] = channel_primary_names()
    translated.pop("primary_spectra", None)
    translated.pop("light_fit", None)
    translated.pop("white_light", None)
    for frame, frame_gains, name in zip(translated["frames"], gains, names):
        frame["light"] = [float(g) for g in frame_gains]
        frame["light_name"] = name
    translated["viewing_light"] = light_gains(meta["viewing_light"], "viewing_light") if "viewing_light" in meta else [1.0, 1.0, 1.0]
    relight = meta.get("relight_lights", {})
    if not isinstance(relight, dict):
        raise FluoNeRFDataError.at(where(transforms_file, None, "relight_lights"), "expected an object of name: light")
    translated["relight_lights"] = {name: light_gains(light, f"relight_lights.{name}") for name, light in relight.items()}
    summary = {
        "white_name": white_name,
        "white_spectrum": white.tolist(),
        "white_response": white_rgb.tolist(),
        "camera": camera_name,
        "camera_source": camera_source,
    }
    return translated, summary
