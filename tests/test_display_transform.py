"""The display transform: white balance and the camera-RGB -> sRGB matrix (fluonerf_ns.spectra.display_transform)."""

from __future__ import annotations

import colour
import numpy as np
import pytest
import torch

from fluonerf_ns.spectra.srgb import linear_to_srgb
from fluonerf_ns.spectra.camera import camera_response, camera_sensitivities
from fluonerf_ns.spectra.display_transform import DisplayTransform, DisplayTransformConfig
from fluonerf_ns.spectra.grid import sd_to_grid
from fluonerf_ns.spectra.lights import blackbody, display_light

PRIMARIES = ("C", "M", "Y")
WHITE = np.full(3, 1 / 3)  # C + M + Y = 2 (R + G + B): the display's white, as the tiny data sets' viewing light


@pytest.fixture(scope="module")
def display():
    spectra = np.stack([display_light(p) for p in PRIMARIES])
    return DisplayTransform(None, spectra, WHITE)


def colorchecker() -> np.ndarray:
    """The 24 ColorChecker reflectances (held out: the matrix is fitted on RAW to ACES' 190)."""
    sds = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    return np.stack([sd_to_grid(sd, extrapolate="constant") for sd in sds.values()])


def reference_srgb(reflectances: np.ndarray, light: np.ndarray) -> np.ndarray:
    """Linear sRGB of reflectances under ``light`` as the CIE 1931 observer sees them, adapted
    (CAT02) from the light's white to D65, white at 1."""
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    matching = np.stack([sd_to_grid(colour.SpectralDistribution(cmfs.signals[label])) for label in cmfs.labels])
    white = light @ matching.T
    xyz = (reflectances * light) @ matching.T / white[1]
    d65 = colour.xy_to_XYZ(colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"])
    adapted = colour.adaptation.chromatic_adaptation_VonKries(xyz, white / white[1], d65, transform="CAT02")
    return colour.XYZ_to_RGB(adapted, "sRGB", apply_cctf_encoding=False)


def lab(linear_srgb: np.ndarray) -> np.ndarray:
    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    return colour.XYZ_to_Lab(colour.RGB_to_XYZ(linear_srgb, "sRGB", apply_cctf_decoding=False), d65)


def test_a_white_reflector_under_the_displays_white_comes_out_neutral(display):
    white_camera = display.white_rgb(WHITE)
    # camera RGB shows it green (the R 0.43 : G 1.00 : B 0.71)
    np.testing.assert_allclose(white_camera / white_camera.max(), [0.433, 1.0, 0.712], atol=0.005)
    # white balance makes it (G, G, G) exactly and the matrix maps (1, 1, 1) to (1, 1, 1) exactly
    # (rows normalised), so what is left is float32 rounding: a few ulps of values near 1
    linear = display.linear(torch.tensor(white_camera / white_camera[1] * 0.8, dtype=torch.float32))
    np.testing.assert_allclose(linear.numpy(), [0.8, 0.8, 0.8], rtol=1e-6)
    # displayed (8 bits), R = G = B to the code value
    encoded = display.encode(torch.tensor(white_camera / white_camera[1] * 0.8, dtype=torch.float32))
    codes = torch.round(encoded * 255)
    assert codes[0] == codes[1] == codes[2], codes
    # with the light's own white balance a white reflector is neutral under any light, here 3000 K
    per_light = display.with_config(DisplayTransformConfig("srgb", "light"))
    warm = np.array([0.1, 0.5, 0.9])
    reflected = torch.tensor(display.white_rgb(warm), dtype=torch.float32)
    out = per_light.linear(reflected, torch.tensor(warm, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(out / out[1], [1.0, 1.0, 1.0], rtol=1e-6)
    # while the viewing light's white balance keeps the light's colour: C + M + Y weights 0.1 : 0.5 : 0.9
    # (yellow-heavy) leave the reflector yellow
    kept = display.linear(reflected, torch.tensor(warm, dtype=torch.float32)).numpy()
    assert kept[0] > kept[2] and kept[1] > kept[2]


def test_the_matrix_maps_colorchecker_camera_rgb_to_their_srgb(display):
    light = display.viewing_spectrum
    reflectances = colorchecker()
    sensitivities = camera_sensitivities()
    camera = camera_response(reflectances * light, sensitivities)
    white = camera_response(light, sensitivities)
    shown = display.linear_numpy(camera) / display.linear_numpy(white)[1]
    reference = reference_srgb(reflectances, light)
    error = colour.delta_E(lab(shown), lab(reference), method="CIE 2000")
    as_is = colour.delta_E(lab(camera / white[1]), lab(reference), method="CIE 2000")
    # measured under the display's white (peaky primaries, a camera far from the Luther condition):
    # mean 3.97, max 8.04 Delta E 2000; camera RGB shown as sRGB: mean 17.9, max 31.8
    assert error.mean() < 4.5 and error.max() < 9.0, (error.mean(), error.max())
    assert as_is.mean() > 3 * error.mean(), (as_is.mean(), error.mean())


def test_camera_mode_and_models_without_spectra_show_camera_rgb(display):
    linear = torch.rand(5, 3, generator=torch.Generator().manual_seed(0))
    camera = display.with_config(DisplayTransformConfig(mode="camera"))
    torch.testing.assert_close(camera.encode(linear, exposure=2.0), linear_to_srgb(linear * 2.0))
    without = DisplayTransform(DisplayTransformConfig(), None, WHITE)
    assert without.mode == "camera"
    torch.testing.assert_close(without.encode(linear), linear_to_srgb(linear))


def test_a_warm_blackbody_reads_warm_and_a_white_light_neutral(display):
    """Under the viewing light's white balance a 3000 K light (fitted or not) raises red against blue."""
    sensitivities = camera_sensitivities()
    warm = camera_response(blackbody(3000.0), sensitivities)
    shown = display.linear_numpy(warm)
    white = display.linear_numpy(display.white_rgb(WHITE))
    assert shown[0] / shown[2] > 3 * white[0] / white[2]
