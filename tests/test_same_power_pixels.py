""""Same power as the viewing light" is one thing: the viewer's panel and fluonerf-render (by default)
give the same 8-bit pixels for the same named light and camera (``fluonerf_ns.lights.power``)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from fluonerf_ns.render.light_options import LightOptions
from fluonerf_ns.render.light_tracks import make_track
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.spec import parse_light
from fluonerf_ns.render.trajectory import render_relit_trajectory, to_uint8
from fluonerf_ns.viewer.panel import RelightingPanel
from fluonerf_ns.viewer.relight import SOURCE_BLACKBODY
from fluonerf_ns.viewer.views import VIEW_RGB
from tests.test_model import make_pipeline
from tests.tiny_dataset import write_tiny_dataset

#: fluonerf-render's light -> the viewer's choice of the same light
LIGHTS = {
    "D65": {"source": "CIE D65"},
    "A": {"source": "CIE A"},
    "led:405": {"source": "LED 405 nm"},
    "blackbody:3000": {"source": SOURCE_BLACKBODY, "blackbody_temperature_K": 3000.0},
}


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    return make_pipeline(write_tiny_dataset(tmp_path_factory.mktemp("scene")))


def rendered_frames(pipeline, camera, normalization, tmp_path):
    """fluonerf-render's 8-bit frame of ``camera`` under each light of LIGHTS (``normalization`` None: its default)."""
    model = pipeline.model
    context = LightContext.from_model(model)
    if normalization is None:  # the tracks `fluonerf-render --light D65 A ...` makes without --light-normalization
        tracks = LightOptions(light=[f"t{i}={spec}" for i, spec in enumerate(LIGHTS)]).light_tracks(context)
    else:
        tracks = [make_track(f"t{i}", [parse_light(spec, context)], context, normalization) for i, spec in enumerate(LIGHTS)]
    frames = {}
    render_relit_trajectory(
        pipeline, copy.deepcopy(camera), tracks, tmp_path / f"{normalization}.png", output_format="images",
        image_format="png", show_progress=False,
        frame_callback=lambda index, track, linear, frame: frames.setdefault(track.label, frame),
    )
    return {spec: frames[f"t{i}"] for i, spec in enumerate(LIGHTS)}


def test_same_power_gives_the_same_pixels_in_the_viewer_and_in_fluonerf_render(pipeline, tmp_path):
    model = pipeline.model.eval()
    camera = copy.deepcopy(pipeline.datamanager.train_dataset.cameras[0:1])
    camera.metadata = {}  # a viewer camera: no light of its own
    model.relighting_panel = RelightingPanel()  # not live: fluonerf-render evaluates the field
    rendered = rendered_frames(pipeline, camera, None, tmp_path)  # fluonerf-render's default is the viewer's
    for spec, frame in rendered_frames(pipeline, camera, "radiant", tmp_path).items():
        np.testing.assert_array_equal(frame, rendered[spec], err_msg=f"{spec}: the default is not 'radiant'")
    as_given = rendered_frames(pipeline, camera, "none", tmp_path)
    assert any(not np.array_equal(as_given[spec], rendered[spec]) for spec in LIGHTS), "'none' cannot be told from the default"
    as_camera_sees = rendered_frames(pipeline, camera, "white", tmp_path)

    panel = model.relighting_panel
    panel.attach(model)
    differs = []
    try:
        for spec, choice in LIGHTS.items():
            light = panel.set_choice(**choice)  # same_power is the panel's default
            assert panel.choice.same_power
            shown = to_uint8(model.get_outputs_for_camera(camera)[VIEW_RGB].detach().cpu().float().numpy())
            assert shown.shape == rendered[spec].shape == (8, 8, 3)
            assert int(np.unique(shown).size) > 1, f"{spec}: a flat frame compares nothing"
            np.testing.assert_array_equal(shown, rendered[spec], err_msg=f"{spec}: viewer and fluonerf-render differ")
            context = LightContext.from_model(model)
            radiant = make_track("r", [parse_light(spec, context)], context, "radiant").coeffs[0]
            np.testing.assert_array_equal(light.coeffs, radiant)
            if not np.array_equal(shown, as_camera_sees[spec]):
                differs.append(spec)
        assert panel.cache.hits == len(LIGHTS) - 1  # every light after the first was a recomposition
    finally:
        model.relighting_panel = RelightingPanel()
    # the camera-response normalisation is another brightness: it is not what "same power" means
    assert differs, "'white' normalisation gave the viewer's pixels for every light; the test cannot tell them apart"


def test_same_power_matches_the_radiant_power_of_the_light_the_primaries_make():
    from fluonerf_ns.lights.power import PowerNormalizationError, same_power
    from fluonerf_ns.spectra.lights import display_light

    spectra = np.stack([display_light(p) for p in ("C", "M", "Y")])
    white, coeffs = np.array([0.2, 0.3, 0.5]), np.array([0.0, 2.0, 0.7])
    scaled = same_power(coeffs, white, spectra)
    assert (scaled @ spectra).sum() == pytest.approx((white @ spectra).sum(), rel=1e-12)
    np.testing.assert_allclose(scaled, coeffs * (scaled[1] / coeffs[1]), rtol=1e-12)  # one factor: the same colour
    assert same_power(coeffs, white).sum() == pytest.approx(1.0, rel=1e-12)  # no spectra: unit power per primary
    np.testing.assert_array_equal(same_power(np.zeros(3), white, spectra), np.zeros(3))
    np.testing.assert_array_equal(same_power(coeffs, white, spectra, "none"), coeffs)
    with pytest.raises(PowerNormalizationError, match="'white' power normalisation needs the primaries' spectra"):
        same_power(coeffs, white, None, "white")
    with pytest.raises(PowerNormalizationError, match="unknown power normalisation 'watts'"):
        same_power(coeffs, white, spectra, "watts")  # type: ignore[arg-type]
