"""The response-aware fit against the paper's plain fit, measured by the oracle on generated scenes."""

from __future__ import annotations

import numpy as np
import pytest

from fluonerf_ns.eval.oracle import oracle_by_fit
from fluonerf_ns.synth.config import SynthConfig
from fluonerf_ns.synth.generate import generate
from tests.shared_data import require_shared_files


@pytest.fixture(scope="module")
def lightstage_oracle(tmp_path_factory):
    bispectral_dir = require_shared_files("bispectral", "*.BFC")[0].parent
    data = generate(
        SynthConfig(
            scene="pumpkin", rig="lightstage", resolution=32, num_train_views=12, num_test_views=2,
            bispectral_dir=bispectral_dir, output_dir=tmp_path_factory.mktemp("ls") / "scene",
            contact_sheet=False, progress=False,
        )
    )
    return oracle_by_fit(data)


@pytest.mark.parametrize("light", ["A", "D65", "LED-B3", "FL2"])
def test_response_fit_reaches_45_db_under_broadband_lights(lightstage_oracle, light):
    response = lightstage_oracle["response"][light]["psnr"]
    plain = lightstage_oracle["spectral"][light]["psnr"]
    print(f"{light}: oracle PSNR (sRGB) plain {plain:.2f} dB, response {response:.2f} dB")
    assert response >= 45.0
    if light in ("A", "D65"):
        assert response >= plain + 20.0


def test_response_fit_is_never_worse_on_the_display_rig(tmp_path):
    data = generate(
        SynthConfig(
            scene="cube-and-ball", rig="display", resolution=32, num_train_views=6, num_test_views=2,
            filtered_lights=True, output_dir=tmp_path / "scene", contact_sheet=False, progress=False,
        )
    )
    results = oracle_by_fit(data)
    lights = [k for k in results["spectral"] if k != "all"]
    assert len(lights) >= 10  # the display colours and the same hues as filtered broadband lights
    for light in lights:
        plain, response = results["spectral"][light]["psnr"], results["response"][light]["psnr"]
        print(f"{light}: plain {plain:.2f} dB, response {response:.2f} dB")
        assert response >= plain - 0.05, light


# flat patches under the display's C, M, Y: the table of issue 17 (docs/light_fitting.md)
SIGNED_TABLE_LIGHTS = ("A", "blackbody:3000", "LED-B3", "D65", "display:R", "display:B")


@pytest.fixture(scope="module")
def flat_patches():
    from fluonerf_ns.materials import checker_material, colour_checker_names, material_from_bfc

    bfc_files = require_shared_files("bispectral", "*.BFC")
    assert len(bfc_files) == 6, f"{bfc_files[0].parent}: expected the 6 shared BFC files"
    return [checker_material(n) for n in colour_checker_names()] + [material_from_bfc(p) for p in bfc_files]


def test_signed_fit_relights_warm_and_saturated_lights_on_a_display(flat_patches):
    """24 ColorChecker + 6 BFC patches: exact per-primary responses composed with each fit, 8-bit sRGB PSNR."""
    from fluonerf_ns.eval.oracle import patch_oracle
    from fluonerf_ns.spectra.camera import camera_sensitivities
    from fluonerf_ns.spectra.fitting import LightFitConfig
    from fluonerf_ns.spectra.lights import display_light, named_light

    sensitivities = camera_sensitivities()
    primaries = np.stack([display_light(p) for p in "CMY"])
    old = LightFitConfig(constraint="nonnegative_coefficients", tikhonov=0.0)
    psnr = {}
    for light in SIGNED_TABLE_LIGHTS:
        target = display_light(light.split(":")[1]) if light.startswith("display:") else named_light(light)
        psnr[light, "old"], _ = patch_oracle(target, primaries, flat_patches, sensitivities, old)
        psnr[light, "new"], fit = patch_oracle(target, primaries, flat_patches, sensitivities, LightFitConfig())
        print(f"{light}: non-negative coefficients {psnr[light, 'old']:.1f} dB, default (signed) {psnr[light, 'new']:.1f} dB, coefficients {np.round(fit.coeffs, 4)}")
        composed = fit.coeffs @ primaries
        # the LSI solve keeps Σ a_c P_c ≥ 0 up to float64 rounding of its terms
        assert composed.min() >= -1e-12 * np.max(np.abs(fit.coeffs) @ primaries), light
        assert psnr[light, "new"] >= psnr[light, "old"] - 0.05, light  # never worse than the former default
    for light in ("A", "blackbody:3000"):
        assert psnr[light, "new"] >= 35.0 and psnr[light, "old"] <= 25.0, light  # measured 39.2 / 38.2 vs 23.0 / 24.1
    for light in ("display:R", "display:B"):
        assert psnr[light, "new"] > 100.0 and psnr[light, "old"] < 20.0, light  # exact (inf) vs 13.2 / 15.7
