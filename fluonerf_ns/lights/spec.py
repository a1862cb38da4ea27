"""The one grammar of a light, and a light's coefficients.

A light is written (on the command line, in a camera path's JSON, in the viewer's presets, or in a
data set) as one of

- a named light: ``D65``, ``A``, ``FL2``, ``display:Apple Studio Display:C`` (see ``fluonerf_ns.spectra.lights``),
  or a light of a family of ``lights/families.py``: ``blackbody:3000``, ``led:450`` or ``led:450:20``
  (peak and half width in nm);
  ``illuminant:NAME`` forces the illuminant where a primary has the same name;
- a primary's name (``C``): that primary alone at intensity 1;
- a spectrum CSV (``lights/warm.csv``, or ``spectra.csv:warm`` for one column of several);
- coefficients, one per primary: ``0.2,0.5,0.3``;

optionally prefixed by a label (``warm=blackbody:3000``) and followed by a power factor
(``blackbody:3000*0.5``). In JSON a light may also be a list of coefficients or an object
(``{"illuminant": "D65", "scale": 2}``, ``{"spectrum": "x.csv", "column": "RP"}``, ``{"coeffs": [...]}``).

A data set's ``light`` entries (docs/data_format.md) are the subset ``grammar="dataset"``: a
primary's name, a list of coefficients, or a ``{"spectrum"|"illuminant", "column", "scale"}``
object, with spectrum files relative to the data set. Both grammars check numbers against float32
and a spectrum file against the primaries' range, and raise ``FluoNeRFDataError`` naming where.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.errors import FluoNeRFDataError
from fluonerf_ns.lights.families import FAMILIES, Params, family as family_entry
from fluonerf_ns.lights.numbers import check_float32_coeffs, float32_number
from fluonerf_ns.spectra.fitting import LightFit
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import UnknownLightError, named_light, read_spectra_csv, spectra_csv_range

Grammar = Literal["cli", "dataset"]
"""``cli``: every form above (command line, camera paths, the viewer); ``dataset``: a data set's ``light`` entries."""

_NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_COEFFS_RE = re.compile(rf"^\s*{_NUMBER}(?:\s*,\s*{_NUMBER})+\s*,?\s*$")
_SCALE_RE = re.compile(rf"^(.+?)\s*\*\s*({_NUMBER})$")
LABEL_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_.-]*)=(.+)$")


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
    """The name in ``FAMILIES`` (``lights/families.py``) of a parametric light (interpolated in its parameters)."""
    params: Mapping[str, float] = field(default_factory=dict, hash=False)
    """A parametric light's named parameters (led: ``peak_nm``, ``half_width_nm``; blackbody: ``temperature_K``)."""
    scale: float = 1.0
    label: Optional[str] = None
    """The user's label (``LABEL=...``), used for file names."""

    @property
    def is_spectral(self) -> bool:
        return self.spectrum is not None


def _fail(where: str, detail: str) -> FluoNeRFDataError:
    return FluoNeRFDataError.at(where, detail)


def _scaled_text(text: str, scale: float) -> str:
    return text + (f" x{scale:.3g}" if scale != 1.0 else "")


def _coeff_text(coeffs: np.ndarray, names: Sequence[str]) -> str:
    return " ".join(f"{name} {value:.3g}" for name, value in zip(names, coeffs))


def _coeffs(values: Any, context: LightContext, where: str) -> np.ndarray:
    if len(values) != context.num_primaries:
        raise _fail(
            where, f"expected {context.num_primaries} coefficients (one per primary {list(context.primary_names)}), got {len(values)}"
        )
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise _fail(where, f"coefficients must be numbers, got {list(values)!r}")
    return np.array([float32_number(v, where, f"coefficient {i}") for i, v in enumerate(values)], np.float64)


def need_spectra(context: LightContext, text: str, where: str, grammar: Grammar = "cli") -> None:
    """Refuse a spectral light where the primaries have no spectra to fit it onto."""
    if context.primary_spectra is not None:
        return
    if grammar == "dataset":
        raise _fail(where, "a light given as a spectrum needs the top-level 'primary_spectra' to fit it onto")
    raise _fail(
        where,
        f"light {text!r} is a spectrum, but this model has no primary spectra (its data set had no "
        "'primary_spectra'), so it cannot be fitted onto the primaries. Give coefficients instead, one per "
        f"primary {', '.join(context.primary_names)} (e.g. {','.join(['0.5'] * context.num_primaries)}), or a primary's name.",
    )


def parametric(family: str, params: Union[Params, Sequence[float]], scale: float = 1.0, label: Optional[str] = None) -> Light:
    """A light of a family of ``FAMILIES``: its parameters by name, or numbers in their order (defaults filled in)."""
    try:
        entry = family_entry(family)
        named = entry.params(params)
        spectrum = entry.spectrum(**named)
    except ValueError as error:  # UnknownLightError too: a value the spectrum function cannot make
        raise FluoNeRFDataError(str(error)) from None
    return Light(_scaled_text(entry.text(named), scale), spectrum=spectrum * scale, family=family, params=named, scale=scale, label=label)


def _named(name: str, context: LightContext, where: str, scale: float, label: Optional[str], grammar: Grammar,
           needs_fit: bool) -> Light:
    kind, _, rest = name.partition(":")
    if kind in FAMILIES and rest:
        try:
            numbers = FAMILIES[kind].read_numbers(rest)
        except ValueError:
            raise _fail(where, f"cannot read the numbers of light {name!r}") from None
        if len(numbers) > len(FAMILIES[kind].parameters):
            raise _fail(where, f"too many numbers in light {name!r}")
        if needs_fit:
            need_spectra(context, name, where, grammar)
        try:
            return parametric(kind, numbers, scale, label)
        except FluoNeRFDataError as error:
            raise _fail(where, str(error)) from None
    try:
        spectrum = named_light(name)
    except UnknownLightError as error:
        if grammar == "dataset":
            raise _fail(where, str(error)) from None
        raise _fail(
            where,
            f"{error}; or a primary's name ({', '.join(context.primary_names)}), a spectrum CSV path, "
            f"or {context.num_primaries} comma-separated coefficients",
        ) from None
    if needs_fit:
        need_spectra(context, name, where, grammar)
    return Light(_scaled_text(name, scale), spectrum=spectrum * scale, scale=scale, label=label)


def _from_csv(path_text: str, column: Optional[str], column_hint: str, base_dir: Path, context: LightContext,
              where: str, scale: float, label: Optional[str], grammar: Grammar, needs_fit: bool) -> Light:
    path = Path(path_text).expanduser()
    if grammar == "dataset":  # a data set's files are relative to the data set, never to the working directory
        path = base_dir / path_text
    elif not path.is_absolute() and not path.is_file():
        path = base_dir / path
    if not path.is_file():
        raise _fail(where, f"spectrum file {path} not found")
    try:
        names, spectra = read_spectra_csv(path)
    except ValueError as error:
        raise _fail(where, str(error)) from None
    required = context.support_range_nm
    if required is not None:  # outside its range a spectrum would silently read as zero
        low, high = spectra_csv_range(path)
        step = WAVELENGTHS_NM[1] - WAVELENGTHS_NM[0]
        if low > required[0] + step or high < required[1] - step:
            raise _fail(
                where, f"{path} covers {low:g}-{high:g} nm but the primaries have power over {required[0]:g}-{required[1]:g} nm"
            )
    if column is None:
        if len(names) != 1:
            raise _fail(where, f"{path} has columns {names}; say which with {column_hint}")
        column = names[0]
    if column not in names:
        raise _fail(where, f"{path} has no column {column!r} (columns: {names})")
    if needs_fit:
        need_spectra(context, f"{path_text}:{column}", where, grammar)
    text = column if len(names) > 1 or column != path.stem else path.stem
    return Light(_scaled_text(text, scale), spectrum=spectra[names.index(column)] * scale, scale=scale, label=label)


def _from_object(spec: dict, context: LightContext, base_dir: Path, where: str, grammar: Grammar, needs_fit: bool) -> Light:
    scale = float32_number(spec.get("scale", 1.0), where, "'scale'")
    label = spec.get("label") if grammar == "cli" else None
    if grammar == "dataset" and needs_fit and ("spectrum" in spec or "illuminant" in spec):
        need_spectra(context, str(spec), where, grammar)  # before reading any file: the data set cannot use it
    if "coeffs" in spec and grammar == "cli":
        coeffs = _coeffs(spec["coeffs"], context, where) * scale
        return Light(_coeff_text(coeffs, context.primary_names), coeffs=coeffs, label=label)
    if "spectrum" in spec:
        column = spec.get("column")
        return _from_csv(str(spec["spectrum"]), None if column is None else str(column), "'column'", base_dir, context,
                         where, scale, label, grammar, needs_fit)
    if "illuminant" in spec:
        return _named(str(spec["illuminant"]), context, where, scale, label, grammar, needs_fit)
    needed = "'spectrum' or 'illuminant'" if grammar == "dataset" else "'coeffs', 'illuminant' or 'spectrum'"
    raise _fail(where, f"a light object needs {needed}, got keys {sorted(spec)}")


def _from_text(spec: str, context: LightContext, base_dir: Path, where: str, needs_fit: bool) -> Light:
    text = spec.strip()
    label = None
    match = LABEL_RE.match(text)
    if match and not _COEFFS_RE.match(text):
        label, text = match.group(1), match.group(2).strip()
    scale = 1.0
    match = _SCALE_RE.match(text)
    if match and not _COEFFS_RE.match(text):
        text, scale = match.group(1).strip(), float32_number(float(match.group(2)), where, "'scale'")
    if _COEFFS_RE.match(text):
        coeffs = _coeffs([float(v) for v in text.split(",") if v.strip()], context, where) * scale
        return Light(_coeff_text(coeffs, context.primary_names), coeffs=coeffs, label=label)
    if text in context.primary_names:
        coeffs = np.zeros(context.num_primaries)
        coeffs[context.primary_names.index(text)] = scale
        return Light(_scaled_text(text, scale), coeffs=coeffs, label=label)
    if text.startswith("illuminant:"):
        return _named(text[len("illuminant:"):], context, where, scale, label, "cli", needs_fit)
    lowered = text.lower()
    if lowered.endswith(".csv") or ".csv:" in lowered:
        index = lowered.rfind(".csv")
        path_text, column = text[: index + 4], text[index + 5 :] or None
        return _from_csv(path_text, column, f"'{path_text}:<column>'", base_dir, context, where, scale, label, "cli", needs_fit)
    return _named(text, context, where, scale, label, "cli", needs_fit)


def parse_light(
    spec: Any,
    context: LightContext,
    base_dir: Path = Path("."),
    where: str = "light",
    grammar: Grammar = "cli",
    needs_fit: bool = True,
) -> Light:
    """Read one light (the forms of the module docstring) in ``grammar``.

    ``where`` prefixes every error (a ``where(...)`` context names the file, frame and field);
    ``needs_fit=False`` reads a spectrum even where the primaries have no spectra to fit it onto
    (the white balance of W-NeRF needs the light's spectrum only).
    """
    if isinstance(spec, Light):
        return spec
    if isinstance(spec, (list, tuple)):
        coeffs = _coeffs(spec, context, where)
        return Light(_coeff_text(coeffs, context.primary_names), coeffs=coeffs)
    if isinstance(spec, dict):
        return _from_object(spec, context, base_dir, where, grammar, needs_fit)
    if grammar == "dataset":
        if isinstance(spec, str):
            if spec not in context.primary_names:
                raise _fail(where, f"unknown primary {spec!r}; primaries are {list(context.primary_names)}")
            coeffs = np.zeros(context.num_primaries)
            coeffs[context.primary_names.index(spec)] = 1.0
            return Light(spec, coeffs=coeffs)
        raise _fail(
            where,
            f"expected a list of {context.num_primaries} coefficients, a primary's name, or a "
            f"{{'spectrum': ...}} / {{'illuminant': ...}} object, got {spec!r}",
        )
    if not isinstance(spec, str) or not spec.strip():
        raise _fail(where, f"expected a light, got {spec!r}")
    return _from_text(spec, context, base_dir, where, needs_fit)


def fit_coeffs(light: Light, context: LightContext, where: Optional[str] = None) -> Tuple[np.ndarray, Optional[LightFit]]:
    """The light's C coefficients (float32-safe), fitting its spectrum onto the primaries (no warnings emitted)."""
    where = light.text if where is None else where
    if light.coeffs is not None:
        return np.asarray(light.coeffs, np.float64), None
    need_spectra(context, light.text, where, "cli")
    fit = context.fit(light.spectrum, name=where)
    if not np.all(np.isfinite(fit.coeffs)):  # pragma: no cover - the fit guards against this
        raise _fail(where, "the light's fit gave non-finite coefficients")
    return check_float32_coeffs(np.asarray(fit.coeffs, np.float64), where), fit


def light_spectrum(light: Light, context: LightContext, where: str = "light") -> np.ndarray:
    """The light's spectrum [N]: its own, or Σ_c a_c P_c for a coefficient light (needs the primaries' spectra)."""
    if light.spectrum is not None:
        return np.asarray(light.spectrum, np.float64)
    if context.primary_spectra is None:
        raise _fail(
            where,
            "white balance needs the spectrum of every light; give the top-level 'primary_spectra' "
            "or the light as {'spectrum': ...} / {'illuminant': ...}",
        )
    return np.asarray(light.coeffs, np.float64) @ context.primary_spectra


def resolve_light(
    light: Any, context: LightContext, data_dir: Path, where: str
) -> Tuple[np.ndarray, Optional[LightFit]]:
    """Coefficients [C] of one data-set ``light`` entry, and the fit when it was a spectrum."""
    return fit_coeffs(parse_light(light, context, data_dir, where, grammar="dataset"), context, where)
