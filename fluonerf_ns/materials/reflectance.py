"""Reflectance spectra from colour-science, on the project grid.

Measured reflectances stop at 380 nm (colour checker) or are recovered over the visible only
(Munsell); they are extended to 300 nm with their first value (constant extrapolation): a
diffuse surface does not go black just below where a spectrometer stopped, and the near-UV
part only matters for light that fluorescent materials would absorb anyway.
"""

from __future__ import annotations

import functools
import json
import os
import warnings
from pathlib import Path

import colour
import numpy as np

from fluonerf_ns.materials.bispectral import BispectralMaterial, reflective_material
from fluonerf_ns.spectra.grid import NUM_WAVELENGTHS, sd_to_grid

DEFAULT_COLOUR_CHECKER = "ColorChecker N Ohta"
DEFAULT_RECOVERY = "Jakob 2019"


def colour_checker_names(checker: str = DEFAULT_COLOUR_CHECKER) -> list:
    """Patch names of a colour checker colour-science ships."""
    if checker not in colour.SDS_COLOURCHECKERS:
        known = ", ".join(sorted(colour.SDS_COLOURCHECKERS.keys()))
        raise ValueError(f"unknown colour checker {checker!r}; colour-science ships: {known}")
    return list(colour.SDS_COLOURCHECKERS[checker].keys())


def colour_checker_reflectance(patch: str, checker: str = DEFAULT_COLOUR_CHECKER) -> np.ndarray:
    """Reflectance [N] of a colour checker patch (e.g. ``"orange"``, ``"neutral 8 (.23 D)"``).

    A unique prefix of the patch name is accepted (``"neutral 8"``).
    """
    names = colour_checker_names(checker)
    matches = [n for n in names if n == patch] or [n for n in names if n.startswith(patch)]
    if len(matches) != 1:
        raise ValueError(f"colour checker {checker!r} has no unique patch {patch!r}; patches: {', '.join(names)}")
    return np.clip(sd_to_grid(colour.SDS_COLOURCHECKERS[checker][matches[0]], extrapolate="constant"), 0.0, 1.0)


def _cache_file() -> Path:
    root = os.environ.get("FLUONERF_CACHE_DIR") or os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "fluonerf_ns" / "munsell_jakob2019.json"


def _jakob2019_coefficients(notation: str, XYZ: np.ndarray, cmfs, illuminant) -> np.ndarray:
    """Jakob & Hanika's three sigmoid-polynomial coefficients for XYZ, cached on disk.

    The optimisation takes about a second per colour; the three numbers it finds are kept in
    a small JSON file in the user's cache folder (keyed by notation and colour-science version)
    so that generating a scene again is fast. An unwritable cache is silently skipped.
    """
    from colour.recovery.jakob2019 import find_coefficients_Jakob2019

    key = f"{notation}|{colour.__version__}"
    path = _cache_file()
    try:
        cache = json.loads(path.read_text())
    except (OSError, ValueError):
        cache = {}
    if key in cache:
        return np.asarray(cache[key], float)
    with colour.utilities.domain_range_scale("ignore"):
        coefficients, _ = find_coefficients_Jakob2019(XYZ, cmfs, illuminant)
    cache[key] = [float(c) for c in coefficients]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(cache, indent=0, sort_keys=True))
        os.replace(tmp, path)
    except OSError:
        pass
    return np.asarray(coefficients, float)


@functools.lru_cache(maxsize=256)
def _munsell_reflectance_cached(notation: str, method: str) -> tuple:
    try:
        xyY = colour.notation.munsell_colour_to_xyY(notation)
    except Exception as error:  # colour raises several types for bad or out-of-gamut notations
        raise ValueError(f"cannot convert Munsell notation {notation!r}: {error}") from None
    XYZ = colour.xyY_to_XYZ(xyY)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # Munsell renotation data are relative to illuminant C
        illuminant = colour.SDS_ILLUMINANTS["C"]
        if method == "Jakob 2019":
            from colour.colorimetry import handle_spectral_arguments
            from colour.recovery.jakob2019 import SPECTRAL_SHAPE_JAKOB2019, sd_Jakob2019

            cmfs, illuminant = handle_spectral_arguments(None, illuminant, shape_default=SPECTRAL_SHAPE_JAKOB2019)
            sd = sd_Jakob2019(_jakob2019_coefficients(notation, XYZ, cmfs, illuminant), cmfs.shape)
        elif method == "Otsu 2018":
            sd = colour.XYZ_to_sd(XYZ, method=method, illuminant=illuminant)
        else:
            raise ValueError(f"unknown reflectance recovery {method!r}; use 'Jakob 2019' or 'Otsu 2018'")
    return tuple(np.clip(sd_to_grid(sd, extrapolate="constant"), 0.0, 1.0))


def munsell_reflectance(notation: str, method: str = DEFAULT_RECOVERY) -> np.ndarray:
    """A smooth reflectance [N] with the colour of a Munsell notation (e.g. ``"5YR 6/10"``).

    colour-science converts the notation to xyY (renotation data, illuminant C) and recovers a
    spectrum: Jakob & Hanika 2019 (smooth sigmoid spectra, bounded in [0, 1]) by default.
    """
    return np.asarray(_munsell_reflectance_cached(notation, method))


def checker_material(patch: str, name: str = "", checker: str = DEFAULT_COLOUR_CHECKER) -> BispectralMaterial:
    """A reflective material with a colour checker patch's reflectance."""
    return reflective_material(name or f"checker:{patch}", colour_checker_reflectance(patch, checker))


def munsell_material(notation: str, name: str = "", method: str = DEFAULT_RECOVERY) -> BispectralMaterial:
    """A reflective material with a Munsell colour."""
    return reflective_material(name or f"munsell:{notation}", munsell_reflectance(notation, method))


#: the forms of ``reflectance_from_spec``, for error messages
REFLECTANCE_SPECS = "'munsell:<notation>', 'checker:<patch>' or 'grey:<value>'"


def reflectance_from_spec(spec: str) -> np.ndarray:
    """A reflectance [N] by spec: ``munsell:<notation>``, ``checker:<patch>`` or ``grey:<value>``."""
    kind, _, value = spec.partition(":")
    if kind == "munsell":
        return munsell_reflectance(value)
    if kind == "checker":
        return colour_checker_reflectance(value)
    if kind == "grey":
        try:
            grey = float(value)
        except ValueError:
            grey = float("nan")
        if not 0.0 <= grey <= 1.0:
            raise ValueError(f"grey reflectance {value!r} must be a number in [0, 1]")
        return np.full(NUM_WAVELENGTHS, grey)
    raise ValueError(f"unknown reflectance spec {spec!r}: use {REFLECTANCE_SPECS}")


def reflective_from_spec(spec: str) -> BispectralMaterial:
    """A reflective material named by its spec (``reflectance_from_spec``)."""
    return reflective_material(spec, reflectance_from_spec(spec))


def colour_checker_materials(checker: str = DEFAULT_COLOUR_CHECKER) -> list:
    """Every patch of a colour checker as a reflective material (``checker:<patch>``)."""
    return [checker_material(patch, checker=checker) for patch in colour_checker_names(checker)]
