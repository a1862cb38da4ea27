"""fluonerf-synth: superposition, why white balance is not relighting, the written data set."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.optimize
import trimesh

from fluonerf_ns.materials import material_from_bfc, reflective_material
from fluonerf_ns.spectra.camera import camera_sensitivities
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import named_light, read_spectra_csv
from fluonerf_ns.synth import SynthConfig, SynthSetup, generate
from fluonerf_ns.synth.cameras import make_camera
from fluonerf_ns.spectra.srgb import linear_to_srgb
from fluonerf_ns.synth.render import SceneRaycaster, render_view
from fluonerf_ns.synth.rigs import EmitterSet, display_rig
from fluonerf_ns.synth.scenes import SCENE_NAMES, MaterialLibrary, build_scene, flat_patch_scene

from tests.shared_data import require_shared_files


def _small_config(tmp_path: Path, **kwargs) -> SynthConfig:
    defaults = dict(resolution=24, num_train_views=6, num_test_views=2, output_dir=tmp_path / "data", progress=False, samples_per_side=2)
    defaults.update(kwargs)
    return SynthConfig(**defaults)


# --------------------------------------------------------------------------------------------
# superposition


def test_superposition_of_lights(tmp_path):
    setup = SynthSetup.from_config(_small_config(tmp_path, scene="pumpkin"))
    view = setup.render("test_v000")
    l1, l2 = named_light("D65"), named_light("led:405")
    a, b = 0.37, 2.9
    combined = view.image(a * l1 + b * l2)
    separate = a * view.image(l1) + b * view.image(l2)
    assert combined.max() > 0
    np.testing.assert_allclose(combined, separate, rtol=0, atol=1e-12 * combined.max())
    # the fluorescent pumpkin makes the image differ from a reflectance-only render
    assert np.abs(view.image(l2) - view.image(l2, fluorescence=False)).max() > 0.05 * view.image(l2).max()


def test_embree_is_used(tmp_path):
    scene = build_scene("cube-and-ball", MaterialLibrary())
    raycaster = SceneRaycaster(scene)
    assert trimesh.ray.has_embree
    assert type(raycaster.intersector).__module__ == "trimesh.ray.ray_pyembree"


def test_every_scene_builds_and_only_woodwork_is_reflective():
    for name in SCENE_NAMES:
        scene = build_scene(name, MaterialLibrary(), backdrop="floor")
        fluorescent = any(m.is_fluorescent for m in scene.materials)
        assert fluorescent == (name != "woodwork"), name
        assert len(scene.objects) >= 4, name


def _short_wavelength_white_balance_ceiling(tmp_path, scene):
    """The bench's display data set of ``scene`` (its test views; few training views): the white-balance
    ceiling averaged over the short-wavelength lights, and the fluorescent share of the test views."""
    from fluonerf_ns.bench.evaluation import white_balance_oracle
    from fluonerf_ns.rigs import RIGS
    from fluonerf_ns.bench.presets import PAINTS_EXTRA_TEST_LIGHTS

    out = generate(SynthConfig(scene=scene, rig="display", output_dir=tmp_path / scene, resolution=32, num_train_views=2, num_test_views=2,
                               extra_test_lights=PAINTS_EXTRA_TEST_LIGHTS, baselines=True, progress=False, contact_sheet=False))
    summary = white_balance_oracle(out)["summary"]
    masks = sorted((out / "ground_truth" / "views").glob("*_fluorescent_mask.png"))
    share = float(np.mean([(cv2.imread(str(m), cv2.IMREAD_GRAYSCALE) > 127).mean() for m in masks]))
    return float(np.mean([summary[light]["psnr"] for light in RIGS["display"].short_lights])), share


def test_in_the_paints_scene_fluorescence_dominates(tmp_path):
    """The bench's paints scene is where white balance fails: over half of every test view fluoresces, and
    the exact white image white-balanced to the short-wavelength lights stays below 32 dB (measured 30.1;
    pumpkin, where the fluorescent objects are small, 38.5)."""
    paints, paints_share = _short_wavelength_white_balance_ceiling(tmp_path, "paints")
    pumpkin, pumpkin_share = _short_wavelength_white_balance_ceiling(tmp_path, "pumpkin")
    assert paints < 31.0 and paints_share > 0.55, (paints, paints_share)
    assert pumpkin > 36.0 and pumpkin_share < 0.2, (pumpkin, pumpkin_share)


# --------------------------------------------------------------------------------------------
# white balance cannot reproduce fluorescence


def _patch_pixel(material, light, sensitivities):
    scene = flat_patch_scene(material)
    camera = make_camera([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], resolution=4, fov_deg=10.0)
    sun = EmitterSet("sun", np.array([[0.0, 0.0, 1.0]]), np.array([1.0]), directional=True)
    return render_view(scene, camera, {"rig": sun}, sensitivities, samples_per_side=1).image(light)[2, 2]


def _metamer(target_rgb, light, sensitivities):
    """The smoothest reflectance in [0, 1] (least squared second difference) with the camera colour
    of ``target_rgb`` under ``light``, at the highest brightness a reflectance can reach
    (fluorescent colours can be brighter than any reflective one)."""
    n = len(WAVELENGTHS_NM)
    design = 10.0 * sensitivities * light[None, :]  # [3, N]
    norm = np.linalg.norm(design)
    second_difference = np.diff(np.eye(n), 2, axis=0)
    for brightness in (1.0, 0.8, 0.6, 0.45, 0.3, 0.2, 0.1):
        target = brightness * np.asarray(target_rgb)
        a = np.vstack([1e3 * design / norm, second_difference])
        y = np.concatenate([1e3 * target / norm, np.zeros(n - 2)])
        reflectance = scipy.optimize.lsq_linear(a, y, bounds=(0.0, 1.0)).x
        if np.linalg.norm(design @ reflectance - target) < 0.01 * np.linalg.norm(target):
            break
    return reflectance


def _wb_material(label: str):
    """The parametric green, or a measured BFC material (shared data: missing fails in CI)."""
    if label == "parametric-green":
        library = MaterialLibrary()
        return library.palette[library.fluorescent("green")]
    return material_from_bfc(require_shared_files("bispectral", f"{label}.BFC")[0])


@pytest.mark.parametrize(
    "label, light_name", [("parametric-green", "display B"), ("POLGREE", "led:405"), ("CIBA12", "led:405")]
)
def test_white_balance_cannot_reproduce_fluorescence(label, light_name):
    """Predict the image under a blue light from the white-light image with per-channel gains
    (a white reflector's colour under blue / under white). For a reflective surface this is only
    approximate; for a fluorescent one the emission excited by the blue light is missed.

    Error: RMS RGB error in units of the white reflector's brightness under the blue light (the
    image-level error relighting cares about). The reflective comparison patch has the same
    camera chromaticity as the fluorescent patch under white light (a smooth metamer).
    """
    fluorescent = _wb_material(label)
    sensitivities = camera_sensitivities()
    rig = display_rig(sensitivities)
    white_light = rig.light("W").spectrum
    blue_light = rig.light("B").spectrum if light_name == "display B" else named_light(light_name)
    white = reflective_material("white", 1.0)
    white_blue = _patch_pixel(white, blue_light, sensitivities)
    gains = white_blue / _patch_pixel(white, white_light, sensitivities)

    fluorescent_white = _patch_pixel(fluorescent, white_light, sensitivities)
    reflective = reflective_material("metamer", _metamer(fluorescent_white, white_light, sensitivities))
    reflective_white = _patch_pixel(reflective, white_light, sensitivities)
    chromaticity = lambda rgb: rgb / rgb.sum()
    assert np.linalg.norm(chromaticity(reflective_white) - chromaticity(fluorescent_white)) < 0.02

    def errors(material, seen_under_white):
        truth = _patch_pixel(material, blue_light, sensitivities)
        difference = np.linalg.norm(gains * seen_under_white - truth)
        return float(difference / np.linalg.norm(white_blue)), float(difference / np.linalg.norm(truth))

    (error_fluorescent, relative_fluorescent) = errors(fluorescent, fluorescent_white)
    (error_reflective, relative_reflective) = errors(reflective, reflective_white)
    print(
        f"white balance under {light_name}, {label}: error (units of white) fluorescent {error_fluorescent:.4f}, "
        f"reflective metamer {error_reflective:.4f}, ratio {error_fluorescent / error_reflective:.1f}; "
        f"relative to each patch's own value: {relative_fluorescent:.3f} vs {relative_reflective:.3f}"
    )
    assert error_fluorescent >= 5.0 * error_reflective
    # the same computation without fluorescence is as good as for the reflective patch
    plain = fluorescent.reflective_part()
    assert errors(plain, _patch_pixel(plain, white_light, sensitivities))[0] < error_fluorescent / 2


# --------------------------------------------------------------------------------------------
# the written data set


@pytest.fixture(scope="module")
def display_dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("display")
    config = _small_config(tmp, scene="cube-and-ball", rig="display", baselines=True)
    return generate(config), config


def _read_png(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, path
    return image[..., ::-1]  # BGR -> RGB


def test_transforms_json_has_the_fields_of_the_data_format(display_dataset):
    out, config = display_dataset
    meta = json.loads((out / "transforms.json").read_text())
    for key in ("camera_model", "fl_x", "fl_y", "cx", "cy", "w", "h", "primaries", "primary_spectra", "image_encoding", "relight_lights", "frames"):
        assert key in meta, key
    assert meta["camera_model"] == "OPENCV" and meta["w"] == meta["h"] == config.resolution
    assert all(meta[k] == 0.0 for k in ("k1", "k2", "p1", "p2"))
    assert meta["primaries"] == ["C", "M", "Y"] and meta["image_encoding"] == "linear"
    names, spectra = read_spectra_csv(out / meta["primary_spectra"])
    assert names == ["C", "M", "Y"] and spectra.shape == (3, len(WAVELENGTHS_NM))
    for name, light in meta["relight_lights"].items():
        assert (out / light["spectrum"]).is_file(), name

    frames = {f["file_path"]: f for f in meta["frames"]}
    train, val, test = meta["train_filenames"], meta["val_filenames"], meta["test_filenames"]
    assert len(train) == config.num_train_views  # round robin: one frame per viewpoint
    assert len(test) == config.num_test_views * 7  # RP P PB BG GY YR W
    assert set(val) <= set(test) and 0 < len(val) < len(test)
    assert set(train) | set(test) == set(frames)
    assert [frames[f]["light"] for f in train[:4]] == ["C", "M", "Y", "C"]
    target = np.array([0.0, 0.05, 0.18])  # cube-and-ball's look-at point
    for path, frame in frames.items():
        assert {"transform_matrix", "light", "light_name", "view_id"} <= set(frame)
        c2w = np.array(frame["transform_matrix"])
        rotation = c2w[:3, :3]
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
        assert np.linalg.det(rotation) == pytest.approx(1.0)
        # OpenGL convention: the camera looks along its -z, towards the scene
        to_target = target - c2w[:3, 3]
        assert -rotation[:, 2] @ to_target / np.linalg.norm(to_target) > 0.999
        if path in test:
            assert frame["light"] == {"spectrum": f"lights/{frame['light_name']}.csv"}
            assert frame["view_id"].startswith("test_")
        else:
            assert frame["light"] == frame["light_name"] and frame["view_id"].startswith("train_")
    # held-out viewpoints are not training viewpoints
    train_poses = {tuple(np.round(np.array(frames[f]["transform_matrix"]).ravel(), 6)) for f in train}
    assert not any(tuple(np.round(np.array(frames[f]["transform_matrix"]).ravel(), 6)) in train_poses for f in test)


def test_images_are_16_bit_and_match_ground_truth(display_dataset):
    out, config = display_dataset
    meta = json.loads((out / "transforms.json").read_text())
    quantum = 0.5 / 65535 + 1e-6
    for path in meta["test_filenames"]:
        image = _read_png(out / path)
        assert image.dtype == np.uint16 and image.shape == (config.resolution, config.resolution, 3)
        truth = np.load(out / "ground_truth" / f"{Path(path).stem}.npy")
        assert truth.dtype == np.float32 and truth.shape == image.shape
        assert np.abs(image / 65535.0 - np.clip(truth, 0, 1)).max() <= quantum
    # training images agree with an exact re-render through the Python API
    setup = SynthSetup.from_dataset(out)
    frame = next(f for f in meta["frames"] if f["file_path"] == meta["train_filenames"][1])
    exact = setup.render_image(frame["view_id"], setup.rig.light(frame["light"]).spectrum)
    image = _read_png(out / frame["file_path"]) / 65535.0
    assert image.max() > 0.05  # exposed, not black
    assert np.abs(image - exact).max() <= quantum
    scene = json.loads((out / "scene.json").read_text())
    assert scene["max_train_value"] <= config.headroom + 1e-9  # no training pixel clips


def test_test_frames_are_exact_combinations_of_primary_images(display_dataset):
    out, _ = display_dataset
    lights = json.loads((out / "ground_truth" / "test_lights.json").read_text())
    assert set(lights) == {"RP", "P", "PB", "BG", "GY", "YR", "W"}
    for view in ("test_v000", "test_v001"):
        primaries = np.load(out / "ground_truth" / "views" / f"{view}_primaries.npy")
        assert primaries.shape[0] == 3
        for name, info in lights.items():
            assert info["in_span"] and info["nonnegative"], name
            coefficients = np.array(info["coefficients"])
            assert np.all(coefficients >= 0)
            truth = np.load(out / "ground_truth" / f"{view}_{name}.npy")
            composed = np.tensordot(coefficients, primaries, axes=1)
            np.testing.assert_allclose(composed, truth, rtol=1e-5, atol=1e-6 * truth.max())
            # and the light file holds that combination of the primary spectra
            _, spectrum = read_spectra_csv(out / info["spectrum"])
            _, primary_spectra = read_spectra_csv(out / "spectra" / "primaries.csv")
            np.testing.assert_allclose(spectrum[0], coefficients @ primary_spectra, rtol=1e-7, atol=1e-9)


def test_view_masks_depth_and_contact_sheet(display_dataset):
    out, config = display_dataset
    views = out / "ground_truth" / "views"
    depth = np.load(views / "test_v000_depth.npy")
    assert depth.shape == (config.resolution,) * 2 and np.all(np.isfinite(depth)) and depth.min() > 0.5
    fluorescent = cv2.imread(str(views / "test_v000_fluorescent_mask.png"), cv2.IMREAD_UNCHANGED)
    edges = cv2.imread(str(views / "test_v000_edge_mask.png"), cv2.IMREAD_UNCHANGED)
    assert 0 < (fluorescent > 0).mean() < 0.5
    assert 0 < (edges > 0).mean() < 0.75  # 24 px images: a 1-pixel dilation covers a lot
    assert (out / "contact_sheet.png").is_file()
    assert not any(p.name.startswith(f".{out.name}.tmp") for p in out.parent.iterdir())


def test_baseline_transforms(display_dataset):
    out, config = display_dataset
    wnerf = json.loads((out / "transforms_wnerf.json").read_text())
    rgbnerf = json.loads((out / "transforms_rgbnerf.json").read_text())
    main = json.loads((out / "transforms.json").read_text())
    assert len(wnerf["train_filenames"]) == config.num_train_views
    assert all(f["light"] == [0.5, 0.5, 0.5] for f in wnerf["frames"] if f["file_path"] in wnerf["train_filenames"])
    assert rgbnerf["primaries"] == ["R", "G", "B"]
    assert (out / rgbnerf["primary_spectra"]).is_file()
    assert wnerf["test_filenames"] == main["test_filenames"] == rgbnerf["test_filenames"]
    for meta in (wnerf, rgbnerf):
        for path in meta["train_filenames"]:
            assert _read_png(out / path).dtype == np.uint16


def test_fluorescent_objects_glow_under_uv(display_dataset):
    out, _ = display_dataset
    setup = SynthSetup.from_dataset(out)
    view = setup.render("test_v000")
    uv = view.image(named_light("led:365")).sum(axis=-1)
    mask = view.fluorescent_fraction > 0.5
    assert uv[mask].mean() > 10 * uv[~mask].mean()
    # under blue, fluorescent pixels are greener (relative to blue) than without fluorescence
    blue = setup.rig.light("B").spectrum
    full, reflective = view.image(blue), view.image(blue, fluorescence=False)
    ratio = lambda im: (im[..., 1] / np.maximum(im[..., 2], 1e-12))[mask].mean()
    assert ratio(full) > 1.5 * ratio(reflective)


def test_lightstage_dataset_and_srgb(tmp_path):
    config = _small_config(
        tmp_path, scene="brighteners", rig="lightstage", num_train_views=12, num_test_views=1, resolution=16,
        single_bulb=True, srgb=True, protocol="all", contact_sheet=False,
    )
    out = generate(config)
    meta = json.loads((out / "transforms.json").read_text())
    assert len(meta["primaries"]) == 12 and meta["primaries"][0] == "led365"
    peaks = [float(p[3:]) for p in meta["primaries"]]
    assert min(peaks) == 365 and max(peaks) == 660
    assert len(meta["train_filenames"]) == 12 * 12  # protocol 'all'
    assert meta["image_encoding"] == "srgb"
    lights = json.loads((out / "ground_truth" / "test_lights.json").read_text())
    assert {"LED-B3", "A", "D65", "FL2", "red-bulb", "green-bulb", "blue-bulb"} <= set(lights)
    assert lights["D65@bulb"]["emitters"] == "bulb" and lights["D65"]["emitters"] == "rig"
    assert lights["D65"]["coefficients"] is None
    for path in meta["test_filenames"]:
        image = _read_png(out / path)
        assert image.dtype == np.uint8
        truth = np.load(out / "ground_truth" / f"{Path(path).stem}.npy")
        assert np.abs(image / 255.0 - linear_to_srgb(truth)).max() <= 0.5 / 255 + 1e-6
    # a single bulb is another spatial distribution: not a rescaling of the stage's image
    d65_stage = np.load(out / "ground_truth" / "test_v000_D65.npy")
    d65_bulb = np.load(out / "ground_truth" / "test_v000_D65_at_bulb.npy")
    ratio = d65_bulb.sum(-1) / np.maximum(d65_stage.sum(-1), 1e-9)
    assert np.std(ratio[d65_stage.sum(-1) > 0.01]) > 0.05


def test_existing_output_is_not_overwritten(tmp_path, display_dataset):
    out, _ = display_dataset
    with pytest.raises(FileExistsError, match="overwrite"):
        generate(SynthConfig(output_dir=out, resolution=8, num_train_views=1, num_test_views=1, progress=False))


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="resolution"):
        SynthConfig(resolution=2).validate()
    with pytest.raises(ValueError, match="bispectral-dir"):
        SynthConfig(materials="bispectral").validate()


def test_cli_parses_and_writes(tmp_path, capsys):
    import tyro

    from fluonerf_ns.synth.cli import main

    out = tmp_path / "woodwork"
    args = ["--scene", "woodwork", "--rig", "lightstage", "--resolution", "12", "--num-train-views", "3",
            "--num-test-views", "1", "--output-dir", str(out), "--no-progress", "--led-peaks-nm", "405", "450", "530", "630"]
    main(tyro.cli(SynthConfig, args=args))
    assert f"wrote {out}" in capsys.readouterr().out
    meta = json.loads((out / "transforms.json").read_text())
    assert meta["primaries"] == ["led405", "led450", "led530", "led630"]
    scene = json.loads((out / "scene.json").read_text())
    assert scene["generator"] and scene["seed"] == 0 and scene["protocol"] == "round-robin"
    assert not any(m["fluorescent"] for m in scene["scene"]["materials"])  # woodwork is purely reflective
    masks = cv2.imread(str(out / "ground_truth" / "views" / "test_v000_fluorescent_mask.png"), cv2.IMREAD_UNCHANGED)
    assert masks.max() == 0


def test_generated_world_stays_z_up_through_nerfstudios_dataparser(display_dataset):
    """Renders and the viewer's initial view of generated scenes stand upright: the world's +z stays +z."""
    import torch

    from fluonerf_ns.dataparsers.fluonerf_dataparser import FluoNeRFDataParserConfig

    out, _ = display_dataset
    outputs = FluoNeRFDataParserConfig(data=out).setup().get_dataparser_outputs("train")
    rotation = outputs.dataparser_transform[:3, :3].double()
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert torch.allclose(rotation @ z, z, atol=1e-9)
    # what nerfstudio's 'up' orientation would have done: tilt +z onto the cameras' mean up vector
    meta = json.loads((out / "transforms.json").read_text())
    ups = np.array([np.array(f["transform_matrix"])[:3, 1] for f in meta["frames"]])
    mean_up = ups.mean(axis=0) / np.linalg.norm(ups.mean(axis=0))
    assert np.degrees(np.arccos(mean_up[2])) > 5.0
