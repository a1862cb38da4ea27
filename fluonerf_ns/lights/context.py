"""What a model or a data set knows about its lights: everything needed to turn a light into coefficients."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Mapping, Optional, Tuple

import numpy as np

from fluonerf_ns.lights.errors import FluoNeRFDataError, where
from fluonerf_ns.spectra.camera import DEFAULT_CAMERA, camera_sensitivities
from fluonerf_ns.spectra.fitting import LightFit, LightFitConfig, fit_light
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import read_spectra_csv


def support_range_nm(spectra: np.ndarray, relative_threshold: float = 1e-3) -> Tuple[float, float]:
    """The wavelength range where any of the spectra [C, N] has power."""
    active = np.flatnonzero(np.max(spectra, axis=0) > relative_threshold * np.max(spectra))
    return float(WAVELENGTHS_NM[active[0]]), float(WAVELENGTHS_NM[active[-1]])


@dataclass(frozen=True)
class LightContext:
    """The primaries (names, spectra), how spectra are fitted onto them, and the viewing light.

    Built from a data set (``from_metadata``: what the dataparser hands the model) or from a loaded
    model (``from_model``); the dataparser, the models, the viewer's panel and ``fluonerf-render``
    all read lights through it.
    """

    primary_names: Tuple[str, ...]
    primary_spectra: Optional[np.ndarray] = None
    """[C, N] on the project grid, or None (then only coefficient lights are accepted)."""
    fit_config: Optional[LightFitConfig] = None
    viewing_coeffs: Optional[np.ndarray] = None
    """[C] the viewing (white) light; None: the average training light, 1/C each."""

    @property
    def num_primaries(self) -> int:
        return len(self.primary_names)

    @property
    def camera(self) -> str:
        """The camera model of the fit (colour-science's default one when there is no fit)."""
        return getattr(self.fit_config, "camera", DEFAULT_CAMERA)

    def camera_sensitivities(self) -> np.ndarray:
        """[3, N] the spectral sensitivities of ``camera`` on the project grid."""
        return camera_sensitivities(self.camera)

    @property
    def reference_coeffs(self) -> np.ndarray:
        """The viewing light's coefficients [C] (1/C each when the data set names none)."""
        if self.viewing_coeffs is not None:
            return np.asarray(self.viewing_coeffs, np.float64)
        return np.full(self.num_primaries, 1.0 / self.num_primaries)

    @property
    def support_range_nm(self) -> Optional[Tuple[float, float]]:
        """Where the primaries have power (a spectrum file must cover it), or None without spectra."""
        return None if self.primary_spectra is None else support_range_nm(self.primary_spectra)

    @classmethod
    def from_metadata(cls, info: Mapping[str, Any]) -> "LightContext":
        """The context of a data set: the dataparser's ``metadata['fluonerf']``."""
        spectra = info.get("primary_spectra")
        viewing = info.get("viewing_coeffs")
        return cls(
            primary_names=tuple(info["primaries"]),
            primary_spectra=None if spectra is None else np.asarray(spectra, np.float64),
            fit_config=info.get("light_fit"),
            viewing_coeffs=None if viewing is None else np.asarray(viewing, np.float64),
        )

    @classmethod
    def from_model(cls, model: Any) -> "LightContext":
        """The context of a loaded FluoNeRF model (``pipeline.model``)."""
        if not hasattr(model, "primary_names") or not hasattr(model, "viewing_coeffs"):
            raise FluoNeRFDataError(
                f"relighting needs a FluoNeRF model (fluonerf, fluonerf-cpu, fluonerf-vanilla); got {type(model).__name__}"
            )
        spectra = getattr(model, "primary_spectra", None)
        viewing = model.viewing_coeffs
        return cls(
            primary_names=tuple(model.primary_names),
            primary_spectra=None if spectra is None else np.asarray(spectra, np.float64),
            fit_config=getattr(model, "light_fit_config", None),
            viewing_coeffs=np.asarray(viewing.detach().cpu().numpy() if hasattr(viewing, "detach") else viewing, np.float64),
        )

    def fit(self, spectrum: np.ndarray, name: str = "light", warn: bool = False) -> LightFit:
        """The fit of a spectrum [N] onto the primaries (``fluonerf_ns.spectra.fitting``)."""
        if self.primary_spectra is None:
            raise FluoNeRFDataError(f"{name}: a light given as a spectrum needs the primaries' spectra to fit it onto")
        return fit_light(spectrum, self.primary_spectra, self.fit_config, name=name, warn=warn)


def load_primary_spectra(meta: dict, primaries: List[str], data_dir: Path, transforms_file: Path) -> Optional[np.ndarray]:
    """A data set's primaries' spectra [C, N] from its top-level ``primary_spectra`` CSV, or None."""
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
