"""Turn a frame's ``light`` entry (coefficients, a primary's name, a spectrum) into C coefficients."""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path
from typing import Any, List, Optional, Sequence, Tuple, Union

import numpy as np

from fluonerf_ns.spectra.fitting import LightFit, LightFitConfig, fit_light
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import UnknownLightError, named_light, read_spectra_csv, spectra_csv_range


class DataContext(str):
    """The 'file: frame i (path): field' prefix of a data error, with its parts as attributes."""

    file: Path
    frame: Optional[int]
    field: Optional[str]
    file_path: Optional[str]

    def __new__(cls, text: str, file: Path, frame: Optional[int] = None, field: Optional[str] = None,
                file_path: Optional[str] = None) -> "DataContext":
        context = super().__new__(cls, text)
        context.file, context.frame, context.field, context.file_path = Path(file), frame, field, file_path
        return context


class FluoNeRFDataError(ValueError):
    """Malformed fluonerf data set; the message names the file, the frame and the field.

    ``file``, ``frame`` (index or None) and ``field`` carry the same as attributes when known.
    """

    def __init__(self, message: str, context: Union[DataContext, Path, None] = None) -> None:
        super().__init__(message)
        print_data_errors_without_traceback()
        self.file: Optional[Path] = context if isinstance(context, Path) else getattr(context, "file", None)
        self.frame: Optional[int] = getattr(context, "frame", None)
        self.field: Optional[str] = getattr(context, "field", None)

    @classmethod
    def at(cls, context: str, detail: str) -> "FluoNeRFDataError":
        """The error ``'<context>: <detail>'``, carrying the context's file, frame and field."""
        return cls(f"{context}: {detail}", context if isinstance(context, (DataContext, Path)) else None)


def where(file: Path, frame_index: Optional[int], field: str, file_path: Optional[str] = None) -> DataContext:
    """The 'file: frame i (path): field' prefix of every data error."""
    frame = "" if frame_index is None else f" frame {frame_index}" + (f" ({file_path})" if file_path else "")
    return DataContext(f"{file}:{frame} field '{field}'", file, frame_index, field, file_path)


def print_data_errors_without_traceback() -> None:
    """Make an uncaught FluoNeRFDataError end the program with its one-line message (exit status 1).

    nerfstudio's CLIs (ns-train, ns-eval, ns-viewer) let exceptions reach the interpreter, which
    would print a traceback; a data error is the user's input, not a bug, so it prints as one
    message. Every other exception keeps the previous hook. Installed when such an error is made.
    """
    previous = sys.excepthook
    if getattr(previous, "_fluonerf_data_errors", False):
        return

    def hook(kind, error, traceback):
        if isinstance(error, FluoNeRFDataError):
            message = str(error)
            if "\nOriginal Traceback" in message:  # re-raised from a DataLoader worker: its last line is ours
                message = message.strip().splitlines()[-1].split("FluoNeRFDataError: ", 1)[-1]
            sys.stderr.write(f"fluonerf: bad data: {message}\n")
            sys.stderr.flush()
            return
        previous(kind, error, traceback)

    hook._fluonerf_data_errors = True  # type: ignore[attr-defined]
    sys.excepthook = hook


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


def safe_name(name: str) -> str:
    """A light's name as it appears in output names, files and the viewer's dropdown."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


#: a relight light's output is ``rgb_<safe name>``; these names would overwrite (``rgb_linear``, the
#: composed prediction that losses and metrics read) or read as nerfstudio's / our built-in outputs
RESERVED_LIGHT_NAMES = ("linear", "depth", "expected_depth", "accumulation", "normals", "pred_normals")
RESERVED_LIGHT_PREFIXES = ("primary", "prop_depth")


def check_light_output_names(names: Sequence[str], context: str, taken: Sequence[str] = ()) -> None:
    """Refuse relight-light names that collide with built-in outputs or, once sanitised, with each other
    (or with ``taken``: names already in use)."""
    owners = {safe_name(name): name for name in taken}
    for name in names:
        if not isinstance(name, str) or not name.strip():
            raise FluoNeRFDataError.at(context, f"a relight light needs a non-empty name, got {name!r}")
        safe = safe_name(name)
        lowered = safe.lower()
        if lowered in RESERVED_LIGHT_NAMES or lowered.startswith(RESERVED_LIGHT_PREFIXES):
            raise FluoNeRFDataError.at(
                context,
                f"light name {name!r} would make output 'rgb_{safe}', which collides with a built-in output "
                f"(reserved: {', '.join(RESERVED_LIGHT_NAMES)}, {'*, '.join(RESERVED_LIGHT_PREFIXES)}*); rename the light",
            )
        if safe in owners:
            raise FluoNeRFDataError.at(
                context, f"light names {owners[safe]!r} and {name!r} both become output 'rgb_{safe}'; rename one"
            )
        owners[safe] = name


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
    scale = float32_number(light.get("scale", 1.0), context, "'scale'")
    if "spectrum" in light:
        path = data_dir / str(light["spectrum"])
        if not path.is_file():
            raise FluoNeRFDataError.at(context, f"spectrum file {path} not found")
        try:
            names, spectra = read_spectra_csv(path)
        except ValueError as error:
            raise FluoNeRFDataError.at(context, str(error)) from None
        if required_range_nm is not None:
            low, high = spectra_csv_range(path)
            step = WAVELENGTHS_NM[1] - WAVELENGTHS_NM[0]
            if low > required_range_nm[0] + step or high < required_range_nm[1] - step:
                raise FluoNeRFDataError.at(
                    context,
                    f"{path} covers {low:g}-{high:g} nm but the primaries have power over "
                    f"{required_range_nm[0]:g}-{required_range_nm[1]:g} nm",
                )
        column = light.get("column")
        if column is None:
            if len(names) != 1:
                raise FluoNeRFDataError.at(context, f"{path} has columns {names}; say which with 'column'")
            return scale * spectra[0]
        if column not in names:
            raise FluoNeRFDataError.at(context, f"{path} has no column {column!r} (columns: {names})")
        return scale * spectra[names.index(column)]
    if "illuminant" in light:
        try:
            return scale * named_light(str(light["illuminant"]))
        except UnknownLightError as error:
            raise FluoNeRFDataError.at(context, str(error)) from None
    raise FluoNeRFDataError.at(context, f"a light object needs 'spectrum' or 'illuminant', got keys {sorted(light)}")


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
            raise FluoNeRFDataError.at(context, f"unknown primary {light!r}; primaries are {list(primaries)}")
        coeffs = np.zeros(num_primaries)
        coeffs[list(primaries).index(light)] = 1.0
        return coeffs, None
    if isinstance(light, (list, tuple)):
        if len(light) != num_primaries:
            raise FluoNeRFDataError.at(
                context, f"expected {num_primaries} coefficients (one per primary {list(primaries)}), got {len(light)}"
            )
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in light):
            raise FluoNeRFDataError.at(context, f"coefficients must be numbers, got {light!r}")
        coeffs = np.array([float32_number(v, context, f"coefficient {i}") for i, v in enumerate(light)])
        return coeffs, None
    if isinstance(light, dict):
        if primary_spectra is None:
            raise FluoNeRFDataError.at(
                context, "a light given as a spectrum needs the top-level 'primary_spectra' to fit it onto"
            )
        spectrum = light_spectrum(light, data_dir, context, support_range_nm(primary_spectra))
        fit = fit_light(spectrum, primary_spectra, fit_config, name=context, warn=False)
        if not np.all(np.isfinite(fit.coeffs)):  # pragma: no cover - the fit guards against this
            raise FluoNeRFDataError.at(context, "the light's fit gave non-finite coefficients")
        return check_float32_coeffs(fit.coeffs, context), fit
    raise FluoNeRFDataError.at(
        context,
        f"expected a list of {num_primaries} coefficients, a primary's name, or a "
        f"{{'spectrum': ...}} / {{'illuminant': ...}} object, got {light!r}",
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
        raise FluoNeRFDataError.at(context, f"spectrum file {path} not found")
    try:
        names, spectra = read_spectra_csv(path)
    except ValueError as error:
        raise FluoNeRFDataError.at(context, str(error)) from None
    missing = [p for p in primaries if p not in names]
    if missing:
        raise FluoNeRFDataError.at(context, f"{path} has no column for primaries {missing} (columns: {names})")
    return np.stack([spectra[names.index(p)] for p in primaries])
