"""fluonerf-render's lights: parsing, interpolation, keyframes, sweeps, normalisation, outputs (no model needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fluonerf_ns.utils.ffmpeg import ensure_ffmpeg_on_path, read_video
from fluonerf_ns.render.light_interpolation import LightKey, interpolate, lights_at
from fluonerf_ns.render.light_keyframes import (
    camera_path_frame_positions,
    camera_path_light_keys,
    keyframe_positions,
    parse_sweep,
    sweep_positions,
)
from fluonerf_ns.render.light_power import normalize, white_response
from fluonerf_ns.render.light_tracks import constant_track, make_track, unique_labels
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.errors import LightSpecError
from fluonerf_ns.lights.spec import fit_coeffs, parse_light
from fluonerf_ns.lights.compose import compose
from fluonerf_ns.render.trajectory import draw_label, output_paths, to_uint8
from fluonerf_ns.spectra.fitting import fit_light
from fluonerf_ns.spectra.lights import blackbody, display_light, named_light, single_led, write_spectra_csv

NAMES = ("C", "M", "Y")


@pytest.fixture(scope="module")
def context() -> LightContext:
    spectra = np.stack([display_light(name) for name in NAMES])
    return LightContext(primary_names=NAMES, primary_spectra=spectra, viewing_coeffs=np.full(3, 1 / 3))


@pytest.fixture(scope="module")
def no_spectra() -> LightContext:
    return LightContext(primary_names=NAMES, primary_spectra=None, viewing_coeffs=np.full(3, 1 / 3))


def test_every_light_form(context, tmp_path):
    coeffs = parse_light("0.2, 0.5,0.3", context)
    assert np.allclose(coeffs.coeffs, [0.2, 0.5, 0.3]) and not coeffs.is_spectral
    primary = parse_light("M", context)
    assert np.allclose(primary.coeffs, [0, 1, 0])
    named = parse_light("D65", context)
    assert np.allclose(named.spectrum, named_light("D65"))
    led = parse_light("led:450:20", context)
    assert led.family == "led" and led.params == {"peak_nm": 450.0, "half_width_nm": 20.0} and np.allclose(led.spectrum, single_led(450, 20))
    assert parse_light("blackbody:3000K", context).params == {"temperature_K": 3000.0}
    scaled = parse_light("warm=blackbody:3000*0.5", context)
    assert scaled.label == "warm" and scaled.scale == 0.5 and np.allclose(scaled.spectrum, 0.5 * blackbody(3000))
    assert np.allclose(parse_light("0.2,0.5,0.3*2", context).coeffs, [0.4, 1.0, 0.6])
    display = parse_light("display:Apple Studio Display:C", context)
    assert np.allclose(display.spectrum, display_light("C"))
    write_spectra_csv(tmp_path / "two.csv", ["warm", "cool"], np.stack([blackbody(3000), blackbody(8000)]))
    write_spectra_csv(tmp_path / "one.csv", ["x"], blackbody(5000)[None])
    assert np.allclose(parse_light(f"{tmp_path}/two.csv:cool", context).spectrum, blackbody(8000))
    assert np.allclose(parse_light("one.csv", context, base_dir=tmp_path).spectrum, blackbody(5000))
    # JSON forms of the data format
    assert np.allclose(parse_light([0, 0, 1], context).coeffs, [0, 0, 1])
    assert np.allclose(parse_light({"illuminant": "A", "scale": 2}, context).spectrum, 2 * named_light("A"))
    assert np.allclose(parse_light({"spectrum": "two.csv", "column": "warm"}, context, tmp_path).spectrum, blackbody(3000))
    assert np.allclose(parse_light({"coeffs": [1, 2, 3]}, context).coeffs, [1, 2, 3])


def test_primary_name_wins_and_illuminant_prefix_forces_the_illuminant():
    spectra = np.stack([display_light(name) for name in "RGB"])
    context = LightContext(primary_names=("A", "G", "B"), primary_spectra=spectra)
    assert np.allclose(parse_light("A", context).coeffs, [1, 0, 0])
    assert np.allclose(parse_light("illuminant:A", context).spectrum, named_light("A"))


@pytest.mark.parametrize(
    "spec, message",
    [
        ("0.2,0.5", "expected 3 coefficients"),
        ("0.2,-0.5,0.1", "non-negative"),
        ("nosuchlight", "unknown light"),
        ("led:abc", "cannot read the numbers"),
        ("missing.csv", "not found"),
        ("blackbody:-5", "positive"),
        ({"foo": 1}, "needs 'coeffs', 'illuminant' or 'spectrum'"),
    ],
)
def test_bad_lights_raise_clear_errors(context, spec, message):
    with pytest.raises(LightSpecError, match=message):
        parse_light(spec, context)


def test_without_primary_spectra_only_coefficient_lights(no_spectra, tmp_path):
    assert np.allclose(parse_light("0.1,0.2,0.3", no_spectra).coeffs, [0.1, 0.2, 0.3])
    assert np.allclose(parse_light("Y", no_spectra).coeffs, [0, 0, 1])
    write_spectra_csv(tmp_path / "one.csv", ["x"], blackbody(5000)[None])
    for spec in ["D65", "led:450", "blackbody:3000", str(tmp_path / "one.csv"), {"illuminant": "A"}]:
        with pytest.raises(LightSpecError, match="no primary spectra.*Give coefficients instead"):
            parse_light(spec, no_spectra)
    with pytest.raises(LightSpecError, match="no primary spectra"):
        parse_sweep("led:400:600", no_spectra)
    with pytest.raises(LightSpecError, match="needs the model's primary spectra"):
        normalize(np.ones(3), "white", no_spectra)
    # coefficient sweeps work without spectra
    keys, _ = parse_sweep("1,0,0~0,0,1", no_spectra)
    lights = lights_at(keys, [0.0, 0.25, 1.0], no_spectra)
    assert np.allclose(lights[1].coeffs, [0.75, 0, 0.25])


def test_fitting_uses_the_fit_config(context):
    light = parse_light("A", context)
    coeffs, fit = fit_coeffs(light, context)
    assert np.allclose(coeffs, fit_light(named_light("A"), context.primary_spectra, warn=False).coeffs)
    assert fit is not None and fit.spectral_residual >= 0


def test_parametric_lights_interpolate_their_parameters(context):
    start, end = parse_light("led:420", context), parse_light("led:660", context)
    middle = interpolate(start, end, 0.5, context)
    assert middle.family == "led" and middle.params == {"peak_nm": 540.0, "half_width_nm": 12.0}
    assert np.allclose(middle.spectrum, single_led(540))  # a sweep, not a cross-fade
    warm = interpolate(parse_light("blackbody:2000", context), parse_light("blackbody:9000*3", context), 0.25, context)
    assert warm.params == {"temperature_K": 3750.0} and np.isclose(warm.scale, 1.5)
    assert np.allclose(warm.spectrum, 1.5 * blackbody(3750))


def test_other_spectra_and_coefficients_interpolate_linearly(context):
    d65, a = parse_light("D65", context), parse_light("A", context)
    mix = interpolate(d65, a, 0.3, context)
    assert np.allclose(mix.spectrum, 0.7 * named_light("D65") + 0.3 * named_light("A"))
    led_to_coeffs = interpolate(parse_light("led:450", context), parse_light("0,1,0", context), 0.5, context)
    assert np.allclose(led_to_coeffs.coeffs, 0.5 * fit_coeffs(parse_light("led:450", context), context)[0] + [0, 0.5, 0])


def test_lights_at_holds_the_ends_and_interpolates_between(context):
    keys = [LightKey(0.5, parse_light("0,0,1", context)), LightKey(0.0, parse_light("1,0,0", context))]
    lights = lights_at(keys, [-0.1, 0.0, 0.25, 0.5, 0.9], context)
    assert np.allclose([l.coeffs for l in lights], [[1, 0, 0], [1, 0, 0], [0.5, 0, 0.5], [0, 0, 1], [0, 0, 1]])


def test_sweeps(context):
    keys, label = parse_sweep("led:380:700", context)
    assert label == "sweep_led_380_700" and [k.light.params["peak_nm"] for k in keys] == [380.0, 700.0]
    lights = lights_at(keys, sweep_positions(5), context)
    assert [l.params["peak_nm"] for l in lights] == [380.0, 460.0, 540.0, 620.0, 700.0]
    keys, _ = parse_sweep("led:400:600:30", context)
    assert keys[0].light.params == {"peak_nm": 400.0, "half_width_nm": 30.0}
    keys, label = parse_sweep("day=D65~A~blackbody:3000", context)
    assert label == "day" and [k.position for k in keys] == [0.0, 0.5, 1.0]
    for bad in ["led:400", "blackbody:1:2:3", "cie:1:2", "D65~"]:
        with pytest.raises(LightSpecError):
            parse_sweep(bad, context)


def test_viewer_keyframe_timing():
    keyframes = [{}, {}, {"override_transition_enabled": True, "override_transition_sec": 3.0}, {}]
    path = {"keyframes": keyframes, "default_transition_sec": 1.0}
    assert np.allclose(keyframe_positions(path), [0, 0.2, 0.8, 1.0])
    path["is_cycle"] = True
    assert np.allclose(keyframe_positions(path), np.array([0, 1, 4, 5, 6]) / 6)
    assert np.allclose(keyframe_positions({"keyframes": [{}, {}, {}]}), [0, 0.5, 1])
    assert np.allclose(camera_path_frame_positions(4), [0, 0.25, 0.5, 0.75])


def test_camera_path_json_light_sources(context):
    frames = [{"camera_to_world": np.eye(4).ravel().tolist(), "fov": 50} for _ in range(10)]
    path = {
        "seconds": 2.0,
        "keyframes": [{"light": "blackbody:2000"}, {}, {"light": "blackbody:9000"}],
        "camera_path": frames,
    }
    context_dir = Path(".")
    keys = camera_path_light_keys(path, context, context_dir)
    assert [(k.position, k.light.params) for k in keys] == [(0.0, {"temperature_K": 2000.0}), (1.0, {"temperature_K": 9000.0})]
    path["camera_path"][5]["light"] = [0, 1, 0]
    path["light_keyframes"] = [{"light": "D65", "time": 0.5}, {"light": "A", "fraction": 0.6}, {"light": "M", "frame": 9}]
    keys = camera_path_light_keys(path, context, context_dir)
    assert sorted(k.position for k in keys) == [0.0, 0.25, 0.5, 0.6, 0.9, 1.0]
    assert camera_path_light_keys({"light": "D65"}, context, context_dir)[0].light.text == "D65"
    with pytest.raises(LightSpecError, match=r"light_keyframes\[0\]"):
        camera_path_light_keys({"light_keyframes": [{"light": "D65"}]}, context, context_dir)
    with pytest.raises(LightSpecError, match=r"keyframes\[1\].light"):
        camera_path_light_keys({"keyframes": [{}, {"light": "bogus"}]}, context, context_dir)


def test_normalisation(context):
    coeffs = np.array([0.5, 2.0, 1.5])
    assert np.isclose(normalize(coeffs, "sum", context).sum(), 1.0)
    white = normalize(coeffs, "white", context)
    assert np.isclose(white_response(white, context), white_response(context.viewing_coeffs, context))
    assert np.allclose(normalize(coeffs, "none", context), coeffs)
    track = make_track("t", [parse_light("blackbody:2000", context), parse_light("blackbody:9000", context)], context, "white")
    responses = [white_response(c, context) for c in track.coeffs]
    assert np.allclose(responses, responses[0])


def test_tracks_fit_once_per_light_and_get_distinct_labels(context):
    track = constant_track(parse_light("D65", context), 4, context)
    assert track.coeffs.shape == (4, 3) and np.allclose(track.coeffs, track.coeffs[0])
    assert track.fits[0] is track.fits[3]
    tracks = [constant_track(parse_light("D65", context), 1, context) for _ in range(3)]
    unique_labels(tracks)
    assert [t.label for t in tracks] == ["D65", "D65_2", "D65_3"]
    data = track.to_json()
    assert data["frames"][2]["light"] == "D65" and len(data["frames"][2]["coeffs"]) == 3
    json.dumps(data)


def test_output_paths(tmp_path):
    out = tmp_path / "renders" / "scene.mp4"
    assert output_paths(out, ["D65"], "video", "separate") == {"D65": out}
    assert output_paths(out, ["D65", "A"], "video", "separate") == {
        "D65": tmp_path / "renders" / "scene_D65.mp4",
        "A": tmp_path / "renders" / "scene_A.mp4",
    }
    assert output_paths(out, ["D65", "A"], "video", "side-by-side") == {"side-by-side": out}
    assert output_paths(out, ["D65", "A"], "images", "separate")["A"] == tmp_path / "renders" / "scene_A"
    assert output_paths(tmp_path / "x", ["D65"], "video", "separate") == {"D65": tmp_path / "x.mp4"}


def test_compose_and_encode_helpers():
    primaries = torch.rand(4, 5, 3, 3)
    coeffs = torch.tensor([0.2, 1.5, 0.0])
    expected = sum(coeffs[c] * primaries[:, :, c] for c in range(3))
    assert torch.allclose(compose(primaries, coeffs), expected, atol=1e-6)
    values = np.array([-0.1, 0.0, 0.5 / 255, 1.5 / 255, 0.5, 1.0, 2.0])
    assert to_uint8(values).tolist() == [0, 0, 1, 2, 128, 255, 255]
    image = np.full((40, 60, 3), 90, np.uint8)
    labelled = draw_label(image, "LED 450 nm")
    assert labelled.shape == image.shape and np.array_equal(labelled[:10], image[:10])
    assert np.any(labelled[-12:] != 90)


def test_imageio_ffmpeg_writes_and_reads_mp4(tmp_path):
    import mediapy

    ensure_ffmpeg_on_path()
    frames = np.zeros((5, 16, 16, 3), np.uint8)
    frames[:, :, :8] = np.linspace(20, 220, 5, dtype=np.uint8)[:, None, None, None]
    mediapy.write_video(tmp_path / "v.mp4", frames, fps=5)
    decoded, fps = read_video(tmp_path / "v.mp4")
    assert decoded.shape == frames.shape and fps == 5.0
    assert np.abs(decoded.astype(int) - frames).mean() < 4
