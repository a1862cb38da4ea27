"""Lights for renders: specifications, keyframes along a path, sweeps, and per-frame coefficients.

A light is given (on the command line, or in a camera path's JSON) as one of

- a named light: ``D65``, ``A``, ``FL2``, ``blackbody:3000``, ``led:450`` or ``led:450:20`` (peak and
  half width in nm), ``display:Apple Studio Display:C`` (see ``fluonerf_ns.spectra.lights``);
  ``illuminant:NAME`` forces the illuminant where a primary has the same name;
- a primary's name (``C``): that primary alone at intensity 1;
- a spectrum CSV (``lights/warm.csv``, or ``spectra.csv:warm`` for one column of several);
- coefficients, one per primary: ``0.2,0.5,0.3``;

optionally prefixed by a label (``warm=blackbody:3000``) and followed by a power factor
(``blackbody:3000*0.5``). In JSON a light may also be a list of coefficients or an object as in
the data format (``{"illuminant": "D65", "scale": 2}``, ``{"spectrum": "x.csv", "column": "RP"}``,
``{"coeffs": [...]}``).

Spectra are fitted onto the model's primary spectra with the model's fit configuration; a model
without primary spectra takes coefficient lights only.

Between two keyframes a light is interpolated:

- two lights of the same parametric family (``led:<peak>[:<width>]``, ``blackbody:<K>``): the
  parameters (peak and width, or temperature) and the power factor are interpolated linearly,
  so ``led:380`` -> ``led:700`` sweeps a narrow band across the spectrum rather than cross-fading
  two LEDs;
- two other spectra: the spectra are interpolated linearly;
- otherwise (a coefficient light at either end): the coefficients are interpolated linearly.

Interpolated spectra are then fitted onto the primaries, frame by frame.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple

import numpy as np

from fluonerf_ns.spectra.fitting import LightFit, LightFitConfig, fit_light
from fluonerf_ns.spectra.lights import (
    DEFAULT_LED_HALF_WIDTH_NM,
    UnknownLightError,
    blackbody,
    named_light,
    read_spectra_csv,
    single_led,
)

Normalization = Literal["none", "sum", "white"]

_NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_COEFFS_RE = re.compile(rf"^\s*{_NUMBER}(?:\s*,\s*{_NUMBER})+\s*,?\s*$")
_SCALE_RE = re.compile(rf"^(.+?)\s*\*\s*({_NUMBER})$")
_LABEL_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_.-]*)=(.+)$")


class LightSpecError(ValueError):
    """A light that cannot be read, or cannot be rendered with this model."""


def safe_label(text: str) -> str:
    """A label safe for file names (as ``lighting.output_name`` sanitises output names)."""
    label = re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")
    return label or "light"


@dataclass(frozen=True)
class LightContext:
    """What a model knows about its lights: everything needed to turn a light into coefficients."""

    primary_names: Tuple[str, ...]
    primary_spectra: Optional[np.ndarray] = None
    """[C, N] on the project grid, or None (then only coefficient lights are accepted)."""
    fit_config: Optional[LightFitConfig] = None
    viewing_coeffs: Optional[np.ndarray] = None

    @property
    def num_primaries(self) -> int:
        return len(self.primary_names)

    @classmethod
    def from_model(cls, model: Any) -> "LightContext":
        """The context of a loaded FluoNeRF model (``pipeline.model``)."""
        if not hasattr(model, "primary_names") or not hasattr(model, "viewing_coeffs"):
            raise LightSpecError(
                f"relighting needs a FluoNeRF model (fluonerf, fluonerf-cpu, fluonerf-vanilla); got {type(model).__name__}"
            )
        spectra = getattr(model, "primary_spectra", None)
        return cls(
            primary_names=tuple(model.primary_names),
            primary_spectra=None if spectra is None else np.asarray(spectra, np.float64),
            fit_config=getattr(model, "light_fit_config", None),
            viewing_coeffs=model.viewing_coeffs.detach().cpu().numpy().astype(np.float64),
        )


@dataclass(frozen=True)
class Light:
    """One light: coefficients, or a spectrum (possibly of a parametric family)."""

    text: str
    """How it is printed (on frames, in logs)."""
    coeffs: Optional[np.ndarray] = field(default=None, compare=False)
    """[C] for coefficient lights."""
    spectrum: Optional[np.ndarray] = field(default=None, compare=False)
    """[N] on the grid, power factor included, for spectral lights."""
    family: Optional[str] = None
    """'led' or 'blackbody' for parametric lights (interpolated in their parameters)."""
    params: Tuple[float, ...] = ()
    """led: (peak nm, half width nm); blackbody: (kelvin,)."""
    scale: float = 1.0
    label: Optional[str] = None
    """The user's label (``LABEL=...``), used for file names."""

    @property
    def is_spectral(self) -> bool:
        return self.spectrum is not None


def _coeff_text(coeffs: np.ndarray, names: Sequence[str]) -> str:
    return " ".join(f"{name} {value:.3g}" for name, value in zip(names, coeffs))


def _check_coeffs(values: Sequence[Any], context: LightContext, where: str) -> np.ndarray:
    if len(values) != context.num_primaries:
        raise LightSpecError(
            f"{where}: expected {context.num_primaries} coefficients (one per primary "
            f"{', '.join(context.primary_names)}), got {len(values)}"
        )
    try:
        coeffs = np.asarray([float(v) for v in values], np.float64)
    except (TypeError, ValueError):
        raise LightSpecError(f"{where}: coefficients must be numbers, got {list(values)!r}") from None
    if not np.all(np.isfinite(coeffs)) or np.any(coeffs < 0):
        raise LightSpecError(f"{where}: coefficients must be finite and non-negative, got {coeffs.tolist()}")
    return coeffs


def _need_spectra(context: LightContext, text: str, where: str) -> None:
    if context.primary_spectra is None:
        raise LightSpecError(
            f"{where}: light {text!r} is a spectrum, but this model has no primary spectra (its data set "
            "had no 'primary_spectra'), so it cannot be fitted onto the primaries. Give coefficients instead, "
            f"one per primary {', '.join(context.primary_names)} (e.g. "
            f"{','.join(['0.5'] * context.num_primaries)}), or a primary's name."
        )


def parametric(family: str, params: Sequence[float], scale: float = 1.0, label: Optional[str] = None) -> Light:
    """A light of a parametric family: ``led`` (peak nm, half width nm) or ``blackbody`` (kelvin)."""
    try:
        if family == "led":
            peak, width = float(params[0]), float(params[1]) if len(params) > 1 else DEFAULT_LED_HALF_WIDTH_NM
            spectrum = single_led(peak, width)
            text = f"LED {peak:.0f} nm" + ("" if width == DEFAULT_LED_HALF_WIDTH_NM else f" ±{width:.0f}")
            params = (peak, width)
        elif family == "blackbody":
            kelvin = float(params[0])
            spectrum = blackbody(kelvin)
            text = f"blackbody {kelvin:.0f} K"
            params = (kelvin,)
        else:  # pragma: no cover - internal
            raise LightSpecError(f"unknown parametric family {family!r}")
    except UnknownLightError as error:
        raise LightSpecError(str(error)) from None
    if scale != 1.0:
        text += f" x{scale:.3g}"
    return Light(text=text, spectrum=spectrum * scale, family=family, params=tuple(params), scale=scale, label=label)


def _named(name: str, context: LightContext, where: str, scale: float, label: Optional[str]) -> Light:
    kind, _, rest = name.partition(":")
    if kind in ("led", "blackbody") and rest:
        try:
            numbers = [float(part.rstrip("Kk") if kind == "blackbody" else part) for part in rest.split(":")]
        except ValueError:
            raise LightSpecError(f"{where}: cannot read the numbers of light {name!r}") from None
        if len(numbers) > (2 if kind == "led" else 1):
            raise LightSpecError(f"{where}: too many numbers in light {name!r}")
        _need_spectra(context, name, where)
        try:
            return parametric(kind, numbers, scale, label)
        except LightSpecError as error:
            raise LightSpecError(f"{where}: {error}") from None
    try:
        spectrum = named_light(name)
    except UnknownLightError as error:
        raise LightSpecError(
            f"{where}: {error}; or a primary's name ({', '.join(context.primary_names)}), a spectrum CSV path, "
            f"or {context.num_primaries} comma-separated coefficients"
        ) from None
    _need_spectra(context, name, where)
    text = name + (f" x{scale:.3g}" if scale != 1.0 else "")
    return Light(text=text, spectrum=spectrum * scale, scale=scale, label=label)


def _from_csv(path_text: str, column: Optional[str], base_dir: Path, context: LightContext, where: str,
              scale: float, label: Optional[str]) -> Light:
    path = Path(path_text).expanduser()
    if not path.is_absolute() and not path.is_file():
        path = base_dir / path
    if not path.is_file():
        raise LightSpecError(f"{where}: spectrum file {path_text} not found")
    try:
        names, spectra = read_spectra_csv(path)
    except ValueError as error:
        raise LightSpecError(f"{where}: {error}") from None
    if column is None:
        if len(names) != 1:
            raise LightSpecError(f"{where}: {path} has columns {names}; say which with '{path_text}:<column>'")
        column = names[0]
    if column not in names:
        raise LightSpecError(f"{where}: {path} has no column {column!r} (columns: {names})")
    _need_spectra(context, f"{path_text}:{column}", where)
    text = (column if len(names) > 1 or column != path.stem else path.stem) + (f" x{scale:.3g}" if scale != 1.0 else "")
    return Light(text=text, spectrum=spectra[names.index(column)] * scale, scale=scale, label=label)


def _scale_of(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise LightSpecError(f"{where}: 'scale' must be a finite non-negative number, got {value!r}")
    return float(value)


def parse_light(spec: Any, context: LightContext, base_dir: Path = Path("."), where: str = "light") -> Light:
    """Read one light (any of the forms of the module docstring). Raises ``LightSpecError``."""
    if isinstance(spec, Light):
        return spec
    if isinstance(spec, (list, tuple)):
        coeffs = _check_coeffs(spec, context, where)
        return Light(text=_coeff_text(coeffs, context.primary_names), coeffs=coeffs)
    if isinstance(spec, dict):
        label = spec.get("label")
        scale = _scale_of(spec.get("scale", 1.0), where)
        if "coeffs" in spec:
            coeffs = _check_coeffs(spec["coeffs"], context, where) * scale
            return Light(text=_coeff_text(coeffs, context.primary_names), coeffs=coeffs, label=label)
        if "illuminant" in spec:
            return _named(str(spec["illuminant"]), context, where, scale, label)
        if "spectrum" in spec:
            return _from_csv(str(spec["spectrum"]), spec.get("column"), base_dir, context, where, scale, label)
        raise LightSpecError(f"{where}: a light object needs 'coeffs', 'illuminant' or 'spectrum', got keys {sorted(spec)}")
    if not isinstance(spec, str) or not spec.strip():
        raise LightSpecError(f"{where}: expected a light, got {spec!r}")
    text = spec.strip()
    label = None
    match = _LABEL_RE.match(text)
    if match and not _COEFFS_RE.match(text):
        label, text = match.group(1), match.group(2).strip()
    scale = 1.0
    match = _SCALE_RE.match(text)
    if match and not _COEFFS_RE.match(text):
        text, scale = match.group(1).strip(), _scale_of(float(match.group(2)), where)
    if _COEFFS_RE.match(text):
        coeffs = _check_coeffs([v for v in text.split(",") if v.strip()], context, where) * scale
        return Light(text=_coeff_text(coeffs, context.primary_names), coeffs=coeffs, label=label)
    if text in context.primary_names:
        coeffs = np.zeros(context.num_primaries)
        coeffs[context.primary_names.index(text)] = scale
        return Light(text=text + (f" x{scale:.3g}" if scale != 1.0 else ""), coeffs=coeffs, label=label)
    if text.startswith("illuminant:"):
        return _named(text[len("illuminant:"):], context, where, scale, label)
    lowered = text.lower()
    if lowered.endswith(".csv") or ".csv:" in lowered:
        index = lowered.rfind(".csv")
        path_text, column = text[: index + 4], text[index + 5 :] or None
        return _from_csv(path_text, column, base_dir, context, where, scale, label)
    return _named(text, context, where, scale, label)


# ---------------------------------------------------------------------------------------------
# coefficients


def fit_coeffs(light: Light, context: LightContext) -> Tuple[np.ndarray, Optional[LightFit]]:
    """The light's C coefficients, fitting its spectrum onto the primaries (no warnings emitted)."""
    if light.coeffs is not None:
        return np.asarray(light.coeffs, np.float64), None
    _need_spectra(context, light.text, "light")
    fit = fit_light(light.spectrum, context.primary_spectra, context.fit_config, name=light.text, warn=False)
    return np.asarray(fit.coeffs, np.float64), fit


def interpolate(a: Light, b: Light, weight: float, context: LightContext) -> Light:
    """The light a fraction ``weight`` of the way from ``a`` to ``b`` (see the module docstring)."""
    if weight <= 0.0:
        return a
    if weight >= 1.0:
        return b
    if a.family is not None and a.family == b.family:
        params = tuple((1 - weight) * pa + weight * pb for pa, pb in zip(a.params, b.params))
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


def sweep_positions(num_frames: int) -> np.ndarray:
    """Positions of the frames of a sweep: the first frame at 0, the last at 1."""
    return np.linspace(0.0, 1.0, num_frames) if num_frames > 1 else np.zeros(max(num_frames, 0))


def parse_sweep(spec: str, context: LightContext, base_dir: Path = Path(".")) -> Tuple[List[LightKey], str]:
    """Keys of a sweep and its label.

    ``led:<start>:<end>[:<half width>]`` sweeps an LED's peak; ``blackbody:<start>:<end>`` a
    temperature; ``LIGHT~LIGHT[~LIGHT...]`` passes through any lights, evenly spaced.
    """
    text = spec.strip()
    label = None
    match = _LABEL_RE.match(text)
    if match:
        label, text = match.group(1), match.group(2).strip()
    where = f"--light-sweep {spec!r}"
    if "~" in text:
        parts = [part.strip() for part in text.split("~")]
        if len(parts) < 2 or not all(parts):
            raise LightSpecError(f"{where}: expected LIGHT~LIGHT[~LIGHT...]")
        lights = [parse_light(part, context, base_dir, where) for part in parts]
        positions = np.linspace(0.0, 1.0, len(lights))
        return [LightKey(float(p), light) for p, light in zip(positions, lights)], label or safe_label("sweep_" + text)
    kind, _, rest = text.partition(":")
    if kind not in ("led", "blackbody") or not rest:
        raise LightSpecError(
            f"{where}: expected 'led:<start nm>:<end nm>[:<half width nm>]', 'blackbody:<start K>:<end K>' "
            "or 'LIGHT~LIGHT[~LIGHT...]'"
        )
    try:
        numbers = [float(part.rstrip("Kk") if kind == "blackbody" else part) for part in rest.split(":")]
    except ValueError:
        raise LightSpecError(f"{where}: cannot read the numbers") from None
    if len(numbers) < 2 or len(numbers) > (3 if kind == "led" else 2):
        raise LightSpecError(f"{where}: expected {'2 or 3' if kind == 'led' else '2'} numbers after '{kind}:'")
    _need_spectra(context, text, where)
    extra = tuple(numbers[2:])
    try:
        start = parametric(kind, (numbers[0], *extra))
        end = parametric(kind, (numbers[1], *extra))
    except LightSpecError as error:
        raise LightSpecError(f"{where}: {error}") from None
    return [LightKey(0.0, start), LightKey(1.0, end)], label or safe_label(f"sweep_{text}")


# ---------------------------------------------------------------------------------------------
# lights in camera-path JSON


def _transition(keyframe: dict, default: float) -> float:
    if keyframe.get("override_transition_enabled") and keyframe.get("override_transition_sec") is not None:
        return float(keyframe["override_transition_sec"])
    return default


def keyframe_positions(camera_path: dict) -> np.ndarray:
    """Where the viewer's keyframes fall along the rendered path (0..1), as the viewer times them.

    The viewer renders frame i at t = i / num_frames of the duration, keyframe k sitting at the sum
    of the transition times before it (``default_transition_sec`` or a keyframe's override); a
    loop (``is_cycle``) returns to the first keyframe at t = 1.
    """
    keyframes = camera_path.get("keyframes") or []
    default = float(camera_path.get("default_transition_sec") or 1.0)
    times = [0.0]
    for keyframe in keyframes[1:]:
        times.append(times[-1] + _transition(keyframe, default))
    if camera_path.get("is_cycle") and keyframes:
        times.append(times[-1] + _transition(keyframes[0], default))
    times = np.asarray(times, np.float64)
    if len(times) < 2 or times[-1] <= 0:
        return np.linspace(0.0, 1.0, len(times)) if len(times) > 1 else np.zeros(len(times))
    return times / times[-1]


def camera_path_light_keys(camera_path: dict, context: LightContext, base_dir: Path, source: str = "camera path") -> List[LightKey]:
    """Light keys of a camera-path JSON (an empty list when it carries no lights).

    Read from, merged: ``keyframes[k].light`` (the viewer's keyframes, at their times);
    ``camera_path[i].light`` (at rendered frame i); ``light_keyframes``: a list of
    ``{"light": ..., "time": <seconds>}`` (or ``"fraction"`` in 0..1, or ``"frame"``); and, only
    when none of these is present, a top-level ``light`` for the whole path.
    """
    keys: List[LightKey] = []
    frames = camera_path.get("camera_path") or []
    num_frames = max(len(frames), 1)
    keyframes = camera_path.get("keyframes") or []
    positions = keyframe_positions(camera_path)
    for index, keyframe in enumerate(keyframes):
        if isinstance(keyframe, dict) and keyframe.get("light") is not None:
            light = parse_light(keyframe["light"], context, base_dir, f"{source}: keyframes[{index}].light")
            keys.append(LightKey(float(positions[index]), light))
    if camera_path.get("is_cycle") and keys and keyframes and keyframes[0].get("light") is not None:
        keys.append(LightKey(1.0, keys[0].light))
    for index, frame in enumerate(frames):
        if isinstance(frame, dict) and frame.get("light") is not None:
            light = parse_light(frame["light"], context, base_dir, f"{source}: camera_path[{index}].light")
            keys.append(LightKey(index / num_frames, light))
    entries = camera_path.get("light_keyframes") or []
    if not isinstance(entries, list):
        raise LightSpecError(f"{source}: 'light_keyframes' must be a list of {{'light': ..., 'time': ...}}")
    seconds = float(camera_path.get("seconds") or 0.0)
    for index, entry in enumerate(entries):
        where = f"{source}: light_keyframes[{index}]"
        if not isinstance(entry, dict) or "light" not in entry:
            raise LightSpecError(f"{where}: expected an object with 'light' and one of 'time', 'fraction', 'frame'")
        if "fraction" in entry:
            position = float(entry["fraction"])
        elif "frame" in entry:
            position = float(entry["frame"]) / num_frames
        elif "time" in entry:
            if seconds <= 0:
                raise LightSpecError(f"{where}: 'time' needs the path's 'seconds'")
            position = float(entry["time"]) / seconds
        else:
            raise LightSpecError(f"{where}: say where the light is with 'time' (s), 'fraction' (0..1) or 'frame'")
        if not math.isfinite(position) or not 0.0 <= position <= 1.0 + 1e-9:
            raise LightSpecError(f"{where}: position {position:g} of the path is outside 0..1")
        keys.append(LightKey(position, parse_light(entry["light"], context, base_dir, f"{where}.light")))
    if not keys and camera_path.get("light") is not None:
        keys.append(LightKey(0.0, parse_light(camera_path["light"], context, base_dir, f"{source}: light")))
    return keys


def camera_path_frame_positions(num_frames: int) -> np.ndarray:
    """Where the viewer puts rendered frame i along its path: i / num_frames."""
    return np.arange(num_frames, dtype=np.float64) / max(num_frames, 1)


# ---------------------------------------------------------------------------------------------
# tracks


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
    return make_track(label or light.label or safe_label(light.text), [light] * num_frames, context, normalization)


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


__all__ = [
    "Light",
    "LightContext",
    "LightKey",
    "LightSpecError",
    "LightTrack",
    "camera_path_frame_positions",
    "camera_path_light_keys",
    "constant_track",
    "fit_coeffs",
    "interpolate",
    "keyframe_positions",
    "lights_at",
    "make_track",
    "normalize",
    "parametric",
    "parse_light",
    "parse_sweep",
    "safe_label",
    "sweep_positions",
    "unique_labels",
    "write_tracks_json",
]
