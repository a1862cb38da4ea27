"""Turn a frame's ``light`` entry (coefficients, a primary's name, a spectrum) into C coefficients."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np

from fluonerf_ns.spectra.fitting import LightFit, LightFitConfig, fit_light
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import UnknownLightError, named_light, read_spectra_csv, spectra_csv_range


class FluoNeRFDataError(ValueError):
    """Malformed fluonerf data set; the message names the file, the frame and the field."""


def where(file: Path, frame_index: Optional[int], field: str, file_path: Optional[str] = None) -> str:
    """The 'file: frame i (path): field' prefix of every data error."""
    frame = "" if frame_index is None else f" frame {frame_index}" + (f" ({file_path})" if file_path else "")
    return f"{file}:{frame} field '{field}'"


def support_range_nm(spectra: np.ndarray, relative_threshold: float = 1e-3) -> Tuple[float, float]:
    """The wavelength range where any of the spectra [C, N] has power."""
    active = np.flatnonzero(np.max(spectra, axis=0) > relative_threshold * np.max(spectra))
    return float(WAVELENGTHS_NM[active[0]]), float(WAVELENGTHS_NM[active[-1]])


def light_spectrum(
    light: Any, data_dir: Path, context: str, required_range_nm: Optional[Tuple[float, float]] = None
) -> np.ndarray:
    """The spectrum of a ``{"spectrum": ...}`` or ``{"illuminant": ...}`` light on the grid.

    A spectrum file must cover ``required_range_nm`` (the primaries' support) up to one grid step,
    since outside its range it would silently read as zero.
    """
    scale = light.get("scale", 1.0)
    if not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale < 0:
        raise FluoNeRFDataError(f"{context}: 'scale' must be a finite non-negative number, got {scale!r}")
    if "spectrum" in light:
        path = data_dir / str(light["spectrum"])
        if not path.is_file():
            raise FluoNeRFDataError(f"{context}: spectrum file {path} not found")
        try:
            names, spectra = read_spectra_csv(path)
        except ValueError as error:
            raise FluoNeRFDataError(f"{context}: {error}") from None
        if required_range_nm is not None:
            low, high = spectra_csv_range(path)
            step = WAVELENGTHS_NM[1] - WAVELENGTHS_NM[0]
            if low > required_range_nm[0] + step or high < required_range_nm[1] - step:
                raise FluoNeRFDataError(
                    f"{context}: {path} covers {low:g}-{high:g} nm but the primaries have power over "
                    f"{required_range_nm[0]:g}-{required_range_nm[1]:g} nm"
                )
        column = light.get("column")
        if column is None:
            if len(names) != 1:
                raise FluoNeRFDataError(f"{context}: {path} has columns {names}; say which with 'column'")
            return scale * spectra[0]
        if column not in names:
            raise FluoNeRFDataError(f"{context}: {path} has no column {column!r} (columns: {names})")
        return scale * spectra[names.index(column)]
    if "illuminant" in light:
        try:
            return scale * named_light(str(light["illuminant"]))
        except UnknownLightError as error:
            raise FluoNeRFDataError(f"{context}: {error}") from None
    raise FluoNeRFDataError(f"{context}: a light object needs 'spectrum' or 'illuminant', got keys {sorted(light)}")


def resolve_light(
    light: Any,
    primaries: Sequence[str],
    primary_spectra: Optional[np.ndarray],
    data_dir: Path,
    context: str,
    fit_config: Optional[LightFitConfig] = None,
) -> Tuple[np.ndarray, Optional[LightFit]]:
    """Coefficients [C] of one light entry, and the fit when it was a spectrum.

    Raises ``FluoNeRFDataError`` with ``context`` (file, frame, field) in the message.
    """
    num_primaries = len(primaries)
    if isinstance(light, str):
        if light not in primaries:
            raise FluoNeRFDataError(f"{context}: unknown primary {light!r}; primaries are {list(primaries)}")
        coeffs = np.zeros(num_primaries)
        coeffs[list(primaries).index(light)] = 1.0
        return coeffs, None
    if isinstance(light, (list, tuple)):
        if len(light) != num_primaries:
            raise FluoNeRFDataError(
                f"{context}: expected {num_primaries} coefficients (one per primary {list(primaries)}), got {len(light)}"
            )
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in light):
            raise FluoNeRFDataError(f"{context}: coefficients must be numbers, got {light!r}")
        coeffs = np.asarray(light, dtype=np.float64)
        if not np.all(np.isfinite(coeffs)):
            raise FluoNeRFDataError(f"{context}: coefficients must be finite, got {light!r}")
        if np.any(coeffs < 0):
            raise FluoNeRFDataError(f"{context}: coefficients must be non-negative, got {light!r}")
        return coeffs, None
    if isinstance(light, dict):
        if primary_spectra is None:
            raise FluoNeRFDataError(
                f"{context}: a light given as a spectrum needs the top-level 'primary_spectra' to fit it onto"
            )
        spectrum = light_spectrum(light, data_dir, context, support_range_nm(primary_spectra))
        fit = fit_light(spectrum, primary_spectra, fit_config, name=context, warn=False)
        if not np.all(np.isfinite(fit.coeffs)):  # pragma: no cover - the fit guards against this
            raise FluoNeRFDataError(f"{context}: the light's fit gave non-finite coefficients")
        return fit.coeffs, fit
    raise FluoNeRFDataError(
        f"{context}: expected a list of {num_primaries} coefficients, a primary's name, or a "
        f"{{'spectrum': ...}} / {{'illuminant': ...}} object, got {light!r}"
    )


def load_primary_spectra(
    meta: dict, primaries: List[str], data_dir: Path, transforms_file: Path
) -> Optional[np.ndarray]:
    """The primaries' spectra [C, N] from the top-level ``primary_spectra`` CSV, or None."""
    if "primary_spectra" not in meta:
        return None
    context = where(transforms_file, None, "primary_spectra")
    path = data_dir / str(meta["primary_spectra"])
    if not path.is_file():
        raise FluoNeRFDataError(f"{context}: spectrum file {path} not found")
    try:
        names, spectra = read_spectra_csv(path)
    except ValueError as error:
        raise FluoNeRFDataError(f"{context}: {error}") from None
    missing = [p for p in primaries if p not in names]
    if missing:
        raise FluoNeRFDataError(f"{context}: {path} has no column for primaries {missing} (columns: {names})")
    return np.stack([spectra[names.index(p)] for p in primaries])
