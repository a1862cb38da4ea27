"""Lights for renders: the grammar of a light specification, and a light's coefficients.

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

Keys along a path and their interpolation: ``light_interpolation`` and ``light_keyframes``; power
normalisation: ``light_power``; per-frame coefficient tracks: ``light_tracks``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence, Tuple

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
