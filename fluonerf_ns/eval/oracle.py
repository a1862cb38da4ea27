"""The oracle ceiling of a light fit: exact primary images composed with fitted coefficients.

No learned model can beat it, since only the fit of each test light onto the primaries is wrong.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
import tyro

from fluonerf_ns.dataparsers.fluonerf_dataparser import parse_lights
from fluonerf_ns.eval.evaluate import oracle_rows
from fluonerf_ns.eval.relighting_metrics import _psnr, encode_8bit
from fluonerf_ns.materials.bispectral import BispectralMaterial
from fluonerf_ns.spectra.fitting import LightFit, LightFitConfig, fit_light

FITS: Dict[str, LightFitConfig] = {
    "spectral": LightFitConfig(metric="spectral"),
    "response": LightFitConfig(metric="response"),
}


def fitted_coefficients(data_dir: Path, fit_config: LightFitConfig) -> Dict[str, np.ndarray]:
    """Each frame's coefficients with its light fitted by ``fit_config`` (frames given as coefficients keep them)."""
    transforms = Path(data_dir) / "transforms.json"
    lights = parse_lights(json.loads(transforms.read_text()), Path(data_dir), transforms, fit_config)
    return lights.coeffs_by_file


def oracle_by_fit(data_dir: Path, fits: Optional[Dict[str, LightFitConfig]] = None) -> Dict[str, Dict]:
    """{fit name: summary per light} of the oracle for each fit."""
    return {name: oracle_rows(data_dir, fitted_coefficients(data_dir, config))["summary"] for name, config in (fits or FITS).items()}


def patch_oracle(
    target: np.ndarray,
    primaries: np.ndarray,
    materials: Sequence[BispectralMaterial],
    sensitivities: np.ndarray,
    fit_config: Optional[LightFitConfig] = None,
    headroom: float = 0.9,
) -> Tuple[float, LightFit]:
    """8-bit sRGB PSNR of flat patches relit by a fit, against their exact response under ``target``.

    Each material is a flat patch lit head-on; its exact camera response to a light L is T L (T its
    transfer matrix, fluorescence included), so the per-primary responses composed with the fitted
    coefficients give T (Σ_c a_c P_c): what a perfect FluoNeRF would show. Both are exposed so the
    brightest exact channel is ``headroom`` of full scale. Returns (PSNR in dB, the fit).
    """
    fit = fit_light(target, primaries, fit_config, warn=False)
    transfer = np.stack([m.transfer_matrix(sensitivities) for m in materials])  # [M, 3, N]
    per_primary = transfer @ np.asarray(primaries, np.float64).T  # [M, 3, C]
    exact = transfer @ np.asarray(target, np.float64)
    relit = per_primary @ fit.coeffs
    exposure = headroom / float(exact.max())
    return _psnr(encode_8bit(relit, exposure), encode_8bit(exact, exposure)), fit


@dataclass
class OracleFits:
    """Print the oracle PSNR of each test light under the plain (paper eq. 4) and the response-aware fit."""

    data: Path
    """A data set made by fluonerf-synth (it has exact per-primary images of its test views)."""
    metric: str = "psnr"
    """Which metric to tabulate (psnr: 8-bit sRGB; psnr_linear; delta_e2000)."""
    record: Optional[Path] = None
    """Also write the table as a run record (the format of docs/records/) to this file."""

    def main(self) -> None:
        results = oracle_by_fit(self.data)
        lights = [k for k in next(iter(results.values())) if k != "all"] + ["all"]
        print(f"oracle {self.metric} of {self.data}")
        print("| light | " + " | ".join(results) + " |")
        print("|---" * (len(results) + 1) + "|")
        for light in lights:
            print(f"| {light} | " + " | ".join(f"{results[f][light][self.metric]:.2f}" for f in results) + " |")
        if self.record is not None:
            import sys

            from fluonerf_ns.utils.records import table_record, write_record

            columns = ["test light", *(f"{name} fit, {self.metric}" for name in results)]
            rows = [[light, *(round(float(results[f][light][self.metric]), 2) for f in results)] for light in lights]
            title = f"Light-fit oracle of {Path(self.data).name}: exact primary images composed with each fit"
            write_record(table_record("Light fits", title, ["fluonerf-oracle", *sys.argv[1:]], columns, rows, order=40), self.record)
            print(f"record: {self.record}")


def entrypoint() -> None:
    tyro.cli(OracleFits).main()


if __name__ == "__main__":
    entrypoint()
