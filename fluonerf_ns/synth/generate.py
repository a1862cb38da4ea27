"""Generate a synthetic fluonerf data set (``generate``) and re-render any view exactly (``SynthSetup``).

Layout written (see docs/data_format.md for transforms.json)::

    <out>/transforms.json, images/*.png, spectra/primaries.csv, lights/<name>.csv
    <out>/ground_truth/<frame stem>.npy              exact linear image of each test frame
    <out>/ground_truth/views/<view>_primaries.npy    [C, H, W, 3] exact per-primary images
    <out>/ground_truth/views/<view>_{fluorescent_mask,edge_mask}.png, <view>_depth.npy
    <out>/ground_truth/test_lights.json              spectrum file and exact coefficients
    <out>/scene.json, contact_sheet.png
    [<out>/transforms_wnerf.json, transforms_rgbnerf.json with --baselines]

Every number written is ``exposure`` times the exact render; one exposure for all frames keeps
superposition across frames. Everything is written to a temporary sibling folder first and
moved into place at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from fluonerf_ns.spectra.camera import camera_sensitivities
from fluonerf_ns.spectra.lights import write_spectra_csv
from fluonerf_ns.synth.cameras import PinholeCamera, make_camera, orbit_positions
from fluonerf_ns.synth.config import SynthConfig
from fluonerf_ns.spectra.srgb import linear_to_srgb
from fluonerf_ns.synth.contact_sheet import contact_sheet
from fluonerf_ns.synth.render import SceneRaycaster, ViewRender, render_view, scene_transfer
from fluonerf_ns.rigs import rig_entry
from fluonerf_ns.synth.rigs import Rig, RigLight, add_test_lights, build_rig
from fluonerf_ns.synth.scenes import MaterialLibrary, Scene, build_scene
from fluonerf_ns.lights.names import file_safe_name

GENERATOR_VERSION = "fluonerf-synth 1.0"


@dataclass
class SynthSetup:
    """A scene, a rig and cameras, ready to render views exactly under any light."""

    config: SynthConfig
    sensitivities: np.ndarray
    scene: Scene
    rig: Rig
    cameras: Dict[str, PinholeCamera]
    """View id ('train_v000', 'test_v000', ...) -> camera."""
    raycaster: SceneRaycaster = field(repr=False)
    transfer: Tuple[np.ndarray, np.ndarray] = field(repr=False)
    exposure: float = 1.0
    """Factor from exact renders to the data set's pixel values (set by ``generate``)."""

    @classmethod
    def from_config(cls, config: SynthConfig) -> "SynthSetup":
        config.validate()
        sensitivities = camera_sensitivities(config.camera)
        rig = build_rig(config.rig, sensitivities, **rig_entry(config.rig).synth_arguments(config))
        add_test_lights(rig, config.extra_test_lights, sensitivities)
        library = MaterialLibrary(
            kind=config.resolved_materials(),
            bispectral_dir=config.bispectral_dir,
            fluorophore_dir=config.fluorophore_dir,
            dye_quantum_yield=config.dye_quantum_yield,
        )
        scene = build_scene(config.scene, library, backdrop=rig.backdrop, seed=config.seed)
        cameras = make_cameras(config, rig, scene)
        return cls(config, sensitivities, scene, rig, cameras, SceneRaycaster(scene), scene_transfer(scene, sensitivities))

    @classmethod
    def from_dataset(cls, path: Union[str, Path]) -> "SynthSetup":
        """Rebuild the setup of a generated data set (its scene.json), with its exposure and cameras."""
        path = Path(path)
        scene_file = path / "scene.json" if path.is_dir() else path
        try:
            meta = json.loads(scene_file.read_text())
            config = SynthConfig.from_json(meta["config"])
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ValueError(f"{scene_file}: not a fluonerf-synth scene.json ({error})") from None
        setup = cls.from_config(config)
        setup.exposure = float(meta["exposure"])
        for view_id, c2w in meta.get("cameras", {}).items():
            camera = setup.cameras.get(view_id)
            if camera is not None:
                camera.camera_to_world = np.asarray(c2w, float)
        return setup

    def render(self, view: Union[str, PinholeCamera]) -> ViewRender:
        """Trace a view (id or camera); its ``image(spectrum)`` is the exact image before exposure."""
        camera = self.cameras[view] if isinstance(view, str) else view
        return render_view(
            self.scene,
            camera,
            self.rig.emitter_sets,
            self.sensitivities,
            self.config.samples_per_side,
            self.raycaster,
            self.transfer,
        )

    def render_image(self, view: Union[str, PinholeCamera], spectrum: np.ndarray, emitters: str = "rig", exposed: bool = True) -> np.ndarray:
        """Exact linear image [H, W, 3] of a view under any spectrum (times the data set's exposure)."""
        image = self.render(view).image(spectrum, emitters)
        return image * self.exposure if exposed else image


def make_cameras(config: SynthConfig, rig: Rig, scene: Scene) -> Dict[str, PinholeCamera]:
    """Training (stratified around the rig's arc) and held-out test cameras, from the seed."""
    rng_train = np.random.default_rng([config.seed, 1])
    rng_test = np.random.default_rng([config.seed, 2])
    kwargs = dict(
        azimuth_range_deg=rig.camera_azimuth_deg,
        elevation_range_deg=rig.camera_elevation_deg,
        radius_range=rig.camera_radius,
    )
    cameras = {}
    for i, eye in enumerate(orbit_positions(rng_train, config.num_train_views, stratified=True, **kwargs)):
        cameras[f"train_v{i:03d}"] = make_camera(eye + scene.target, scene.target, config.resolution, config.fov_deg)
    for i, eye in enumerate(orbit_positions(rng_test, config.num_test_views, stratified=False, **kwargs)):
        cameras[f"test_v{i:03d}"] = make_camera(eye + scene.target, scene.target, config.resolution, config.fov_deg)
    return cameras


@dataclass
class _Frame:
    file_path: str
    view_id: str
    split: str
    light_json: object
    light_name: str
    image: np.ndarray  # exact linear render before exposure, float32 [H, W, 3]


def _progress(iterable, total: int, description: str, enabled: bool):
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=description, unit="view", leave=False)


def _write_image(path: Path, linear: np.ndarray, srgb: bool) -> None:
    if srgb:
        data = np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8)
    else:
        data = np.round(np.clip(linear, 0.0, 1.0) * 65535.0).astype(np.uint16)
    # OpenCV writes BGR
    if not cv2.imwrite(str(path), np.ascontiguousarray(data[..., ::-1])):
        raise OSError(f"{path}: could not write image")


def _mask_png(path: Path, mask: np.ndarray) -> None:
    if not cv2.imwrite(str(path), np.where(mask, 255, 0).astype(np.uint8)):
        raise OSError(f"{path}: could not write mask")


def _light_file(rig_light: RigLight) -> str:
    return f"lights/{file_safe_name(rig_light.name)}.csv"


def generate(config: SynthConfig) -> Path:
    """Render and write the data set of ``config``; returns the output folder."""
    started = time.perf_counter()
    out = config.resolved_output_dir().resolve()
    if out.exists() and not config.overwrite:
        raise FileExistsError(f"{out}: output folder exists (use --overwrite to replace it)")
    setup = SynthSetup.from_config(config)
    rig, scene = setup.rig, setup.scene
    timings = {"setup_s": time.perf_counter() - started}

    primaries = rig.primaries
    train_views = [v for v in setup.cameras if v.startswith("train_")]
    test_views = [v for v in setup.cameras if v.startswith("test_")]
    frames: List[_Frame] = []
    baseline_frames: Dict[str, List[_Frame]] = {"wnerf": [], "rgbnerf": []}
    view_truth: Dict[str, dict] = {}
    contact_view: Optional[ViewRender] = None

    render_started = time.perf_counter()
    all_views = train_views + test_views
    for view_index, view_id in enumerate(_progress(all_views, len(all_views), "rendering", config.progress)):
        view = setup.render(view_id)
        if view_id.startswith("train_"):
            index = view_index
            lights = primaries if config.protocol == "all" else [primaries[index % len(primaries)]]
            images = view.images(np.stack([rig.light(n).spectrum for n in lights]))
            for name, image in zip(lights, images):
                frames.append(_Frame(f"images/{view_id}_{file_safe_name(name)}.png", view_id, "train", name, name, image.astype(np.float32)))
            if config.baselines:
                white = rig.baseline_white
                baseline_frames["wnerf"].append(
                    _Frame(
                        f"images/wnerf_{view_id}.png", view_id, "train", [float(c) for c in white.coefficients], white.name,
                        view.image(white.spectrum, white.emitters).astype(np.float32),
                    )
                )
                rgb = rig.baseline_rgb
                chosen = rgb if config.protocol == "all" else [rgb[index % len(rgb)]]
                for light in chosen:
                    baseline_frames["rgbnerf"].append(
                        _Frame(
                            f"images/rgbnerf_{view_id}_{file_safe_name(light.name)}.png", view_id, "train", light.name, light.name,
                            view.image(light.spectrum, light.emitters).astype(np.float32),
                        )
                    )
        else:
            for name in rig.test_lights:
                light = rig.light(name)
                frames.append(
                    _Frame(
                        f"images/{view_id}_{file_safe_name(name)}.png", view_id, "test", {"spectrum": _light_file(light)}, name,
                        view.image(light.spectrum, light.emitters).astype(np.float32),
                    )
                )
            view_truth[view_id] = {
                "primaries": view.images(rig.primary_spectra).astype(np.float32),
                "depth": view.depth.astype(np.float32),
                "fluorescent_mask": view.fluorescent_fraction > 0.5,
                "edge_mask": view.edge_mask(radius=1),
            }
            if contact_view is None:
                contact_view = view
    timings["render_s"] = time.perf_counter() - render_started

    # one exposure for everything
    train_max = max(float(f.image.max()) for f in frames + baseline_frames["wnerf"] + baseline_frames["rgbnerf"] if f.split == "train")
    test_max = max(float(f.image.max()) for f in frames if f.split == "test")
    reference = max(train_max, test_max) if config.exposure_reference == "all" else train_max
    if reference <= 0:
        raise RuntimeError(f"scene {scene.name!r} renders black under rig {rig.name!r}; check the emitters and cameras")
    exposure = config.headroom / reference
    setup.exposure = exposure

    write_started = time.perf_counter()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        for sub in ("images", "spectra", "lights", "ground_truth/views"):
            (tmp / sub).mkdir(parents=True, exist_ok=True)
        everything = frames + baseline_frames["wnerf"] + baseline_frames["rgbnerf"]
        for frame in _progress(everything, len(everything), "writing", config.progress):
            _write_image(tmp / frame.file_path, frame.image * exposure, config.srgb)
            if frame.split == "test":
                np.save(tmp / "ground_truth" / f"{Path(frame.file_path).stem}.npy", (frame.image * exposure).astype(np.float32))
        for view_id, truth in view_truth.items():
            views_dir = tmp / "ground_truth" / "views"
            np.save(views_dir / f"{view_id}_primaries.npy", (truth["primaries"] * exposure).astype(np.float32))
            np.save(views_dir / f"{view_id}_depth.npy", truth["depth"])
            _mask_png(views_dir / f"{view_id}_fluorescent_mask.png", truth["fluorescent_mask"])
            _mask_png(views_dir / f"{view_id}_edge_mask.png", truth["edge_mask"])

        write_spectra_csv(tmp / "spectra" / "primaries.csv", primaries, rig.primary_spectra)
        test_lights_json = {}
        for name in rig.test_lights:
            light = rig.light(name)
            write_spectra_csv(tmp / _light_file(light), [light.name], light.spectrum[None])
            test_lights_json[name] = {
                "spectrum": _light_file(light),
                "coefficients": None if light.coefficients is None else [float(c) for c in light.coefficients],
                "in_span": light.coefficients is not None,
                "nonnegative": None if light.coefficients is None else bool(np.all(light.coefficients >= 0)),
                "emitters": light.emitters,
                "description": light.description,
            }
        (tmp / "ground_truth" / "test_lights.json").write_text(json.dumps(test_lights_json, indent=2))

        cameras_json = {v: c.camera_to_world.tolist() for v, c in setup.cameras.items()}
        test_frames = [f for f in frames if f.split == "test"]
        val_frames = _val_subset(test_frames, config.num_val_frames)
        encoding = "srgb" if config.srgb else "linear"
        intrinsics = setup.cameras[train_views[0]].intrinsics_json()
        relight = {name: {"spectrum": _light_file(rig.light(name))} for name in rig.test_lights}
        viewing = _viewing_light(rig)
        _write_transforms(tmp / "transforms.json", intrinsics, frames, setup, primaries, "spectra/primaries.csv", encoding, relight, viewing, val_frames)
        if config.baselines:
            white = rig.baseline_white
            _write_transforms(
                tmp / "transforms_wnerf.json", intrinsics, baseline_frames["wnerf"] + test_frames, setup, primaries,
                "spectra/primaries.csv", encoding, relight, [float(c) for c in white.coefficients], val_frames,
            )
            rgb_names = [l.name for l in rig.baseline_rgb]
            write_spectra_csv(tmp / "spectra" / "primaries_rgbnerf.csv", rgb_names, np.stack([l.spectrum for l in rig.baseline_rgb]))
            _write_transforms(
                tmp / "transforms_rgbnerf.json", intrinsics, baseline_frames["rgbnerf"] + test_frames, setup, rgb_names,
                "spectra/primaries_rgbnerf.csv", encoding, relight, [1.0, 1.0, 1.0], val_frames,
            )

        if config.contact_sheet and contact_view is not None:
            contact_sheet(
                contact_view, _contact_lights(rig), setup.sensitivities, tmp / "contact_sheet.png",
                white_spectrum=rig.light(rig.white_light).spectrum,
            )

        clipped = float(np.mean([np.mean(f.image * exposure >= 1.0) for f in test_frames]))
        timings["write_s"] = time.perf_counter() - write_started
        timings["total_s"] = time.perf_counter() - started
        scene_json = {
            "generator": GENERATOR_VERSION,
            "scene": scene.summary(),
            "rig": rig.summary(),
            "seed": config.seed,
            "protocol": config.protocol,
            "camera": {"sensitivities": config.camera, **intrinsics, "fov_deg": config.fov_deg, "samples_per_side": config.samples_per_side},
            "exposure": exposure,
            "exposure_reference": config.exposure_reference,
            "headroom": config.headroom,
            "image_encoding": encoding,
            "max_train_value": train_max * exposure,
            "max_test_value": test_max * exposure,
            "test_fraction_clipped": clipped,
            "num_frames": {"train": sum(f.split == "train" for f in frames), "test": len(test_frames), "val": len(val_frames)},
            "cameras": cameras_json,
            "model": "direct light only, Lambertian reflection and fluorescence, shadow rays, box-filtered pixels; "
            "pixel = exposure * sum_m G_m (T_m @ L)",
            "timings": timings,
            "config": config.to_json(),
        }
        (tmp / "scene.json").write_text(json.dumps(scene_json, indent=2))

        # move into place
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            out.rename(old)
        tmp.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _val_subset(test_frames: Sequence[_Frame], count: int) -> List[_Frame]:
    if count <= 0 or not test_frames:
        return []
    count = min(count, len(test_frames))
    # spread over views and lights
    step = len(test_frames) / count
    return [test_frames[int(i * step)] for i in range(count)]


def _viewing_light(rig: Rig):
    white = rig.light(rig.white_light)
    if white.coefficients is not None and white.emitters == "rig":
        return [float(c) for c in white.coefficients]
    return {"spectrum": _light_file(white)}


def _contact_lights(rig: Rig) -> List[Tuple[str, np.ndarray, str]]:
    lights = [
        (rig.white_light, rig.light(rig.white_light).spectrum, "rig"),
        (rig.blue_light, rig.light(rig.blue_light).spectrum, "rig"),
    ]
    return lights + [(name, spectrum, "rig") for name, spectrum in rig.contact_lights]


def _write_transforms(
    path: Path,
    intrinsics: dict,
    frames: Sequence[_Frame],
    setup: SynthSetup,
    primaries: Sequence[str],
    primary_spectra: str,
    encoding: str,
    relight: dict,
    viewing_light,
    val_frames: Sequence[_Frame],
) -> None:
    data = dict(intrinsics)
    data.update(
        {
            "primaries": list(primaries),
            "primary_spectra": primary_spectra,
            "image_encoding": encoding,
            "viewing_light": viewing_light,
            "relight_lights": relight,
            # the generated world is exactly z up: nerfstudio's default orientation ('up') would rotate the
            # cameras' mean up vector onto +z, tilting the scene by the cameras' mean elevation
            "orientation_override": "none",
            "frames": [
                {
                    "file_path": f.file_path,
                    "transform_matrix": setup.cameras[f.view_id].camera_to_world.tolist(),
                    "light": f.light_json,
                    "light_name": f.light_name,
                    "view_id": f.view_id,
                }
                for f in frames
            ],
            "train_filenames": [f.file_path for f in frames if f.split == "train"],
            "val_filenames": [f.file_path for f in val_frames],
            "test_filenames": [f.file_path for f in frames if f.split == "test"],
        }
    )
    path.write_text(json.dumps(data, indent=2))
