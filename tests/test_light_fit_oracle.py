"""The response-aware fit against the paper's plain fit, measured by the oracle on generated scenes."""

from __future__ import annotations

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
