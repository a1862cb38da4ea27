"""Helpers around a processed data set: downscaling (16-bit aware) and comparison with ground truth."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional, Tuple

import cv2
import numpy as np

from fluonerf_ns.data.image_io import default_encoding, image_bit_depth, read_linear_image
from fluonerf_ns.spectra.srgb import linear_to_srgb
from fluonerf_ns.process.errors import ProcessError
from fluonerf_ns.process.output import write_image_atomic, write_text_atomic
from fluonerf_ns.process.poses import pose_errors

# ---------------------------------------------------------------------------------------------
# downscaling


@dataclass(kw_only=True)
class DownscaleConfig:
    """Downscale a data set's images by an integer factor, in linear light, keeping clipped pixels clipped."""

    data: Path
    """Data set folder (with transforms.json)."""
    factor: int = 2
    """Integer downscale factor."""
    output_dir: Optional[Path] = None
    """Write a standalone downscaled copy of the data set here (ground truth and masks too). Default: write
    <data>/images_<factor>/ for nerfstudio's --pipeline.datamanager.dataparser.downscale-factor."""
    overwrite: bool = False
    """Replace existing downscaled files (without it, only files that are missing or unreadable are written)."""


def _blocks(array: np.ndarray, factor: int) -> np.ndarray:
    h, w = array.shape[:2]
    h, w = h // factor * factor, w // factor * factor
    cropped = array[:h, :w]
    return cropped.reshape(h // factor, factor, w // factor, factor, *array.shape[2:])


def downscale_linear(linear: np.ndarray, valid: np.ndarray, factor: int) -> Tuple[np.ndarray, np.ndarray]:
    """Block means of a linear image (cropped to a multiple of ``factor`` at the right and bottom), and
    which output pixels saw no clipped input pixel."""
    mean = _blocks(linear.astype(np.float64), factor).mean(axis=(1, 3))
    ok = _blocks(valid, factor).all(axis=(1, 3))
    return mean, ok


def is_complete_image(path: Path, shape: Tuple[int, int]) -> bool:
    """Whether ``path`` decodes fully to an image of ``shape`` (H, W): not a file truncated by a crash."""
    import PIL.Image

    try:
        with PIL.Image.open(path) as image:
            image.load()  # raises on truncated data (cv2 only warns and may return a partial image)
            return (image.height, image.width) == tuple(shape)
    except (OSError, ValueError, SyntaxError):
        return False


def write_like(path: Path, linear: np.ndarray, valid: np.ndarray, encoding: str) -> None:
    """Write linear values in the data set's encoding (16-bit linear or 8-bit sRGB PNG); clipped pixels at full scale."""
    values = np.where(valid[..., None], np.clip(linear, 0.0, 1.0), 1.0)
    if encoding == "srgb":
        data = np.round(linear_to_srgb(values) * 255.0).astype(np.uint8)
    else:
        data = np.round(values * 65535.0).astype(np.uint16)
    write_image_atomic(path, data[..., ::-1])


def downscale_dataset(config: DownscaleConfig) -> Path:
    data = Path(config.data)
    transforms = data / "transforms.json" if data.is_dir() else data
    data = transforms.parent
    if not transforms.is_file():
        raise ProcessError(f"{transforms}: not found")
    factor = int(config.factor)
    if factor < 2:
        raise ProcessError(f"--factor must be an integer >= 2, got {config.factor}")
    meta = json.loads(transforms.read_text())
    frames = meta["frames"]
    first = data / frames[0]["file_path"]
    encoding = meta.get("image_encoding") or default_encoding(image_bit_depth(first))
    saturation = float(meta.get("saturation_level", 0.999))
    standalone = config.output_dir is not None
    out = Path(config.output_dir) if standalone else data
    if standalone:
        if out.exists() and any(out.iterdir()) and not config.overwrite:
            raise ProcessError(f"{out}: exists and is not empty (use --overwrite)")
        out.mkdir(parents=True, exist_ok=True)
        # the old transforms.json goes first and the new one comes last: never one beside the other run's images
        (out / "transforms.json").unlink(missing_ok=True)
    names = [Path(f["file_path"]).name for f in frames]
    if len(set(names)) != len(names):
        raise ProcessError("frames share file names; cannot put them into one downscaled folder")
    folder = out / ("images" if standalone else f"images_{factor}")
    for frame in frames:
        source = data / frame["file_path"]
        target = folder / Path(frame["file_path"]).name
        if not standalone and not config.overwrite and target.exists():
            shape = _downscaled_shape(frame, meta, source, factor)
            if is_complete_image(target, shape) and (
                "mask_path" not in frame or is_complete_image(out / f"masks_{factor}" / Path(frame["mask_path"]).name, shape)
            ):
                continue
            print(f"{target}: incomplete or of another size (an interrupted run?): writing it again")
        linear, valid = read_linear_image(source, encoding, saturation)
        small, ok = downscale_linear(linear, valid, factor)
        # nerfstudio looks for images_<factor>/<same file name>; a standalone copy is all PNG
        write_like(target.with_suffix(".png") if standalone else target, small, ok, encoding)
        if standalone:
            frame["file_path"] = f"images/{target.with_suffix('.png').name}"
            _scale_intrinsics(frame, factor)
        if "mask_path" in frame:
            mask = cv2.imread(str(data / frame["mask_path"]), cv2.IMREAD_GRAYSCALE)
            small_mask = _blocks(mask > 127, factor).all(axis=(1, 3))
            mask_target = out / ("masks" if standalone else f"masks_{factor}") / Path(frame["mask_path"]).name
            write_image_atomic(mask_target, np.where(small_mask, 255, 0).astype(np.uint8))
            if standalone:
                frame["mask_path"] = f"masks/{mask_target.name}"
    if not standalone:
        return folder
    _scale_intrinsics(meta, factor)
    renames = {old: f"images/{Path(old).with_suffix('.png').name}" for old in [f["file_path"] for f in json.loads(transforms.read_text())["frames"]]}
    for key in ("train_filenames", "val_filenames", "test_filenames"):
        if key in meta:
            meta[key] = [renames.get(p, p) for p in meta[key]]
    for sub in ("spectra", "lights"):
        if (data / sub).is_dir():
            shutil.copytree(data / sub, out / sub, dirs_exist_ok=True)
    for extra in ("scene.json", "sparse_pc.ply", "process_report.json"):
        if (data / extra).is_file():
            shutil.copy2(data / extra, out / extra)
    truth = data / "ground_truth"
    if truth.is_dir():
        for path in truth.rglob("*"):
            if path.is_dir():
                continue
            target = out / path.relative_to(data)
            target.parent.mkdir(parents=True, exist_ok=True)
            if path.suffix == ".npy":
                array = np.load(path)
                if array.ndim == 4:  # [C, H, W, 3] primaries
                    small = np.stack([_blocks(a, factor).mean(axis=(1, 3)) for a in array])
                else:
                    small = _blocks(array, factor).mean(axis=(1, 3))
                np.save(target, small.astype(array.dtype))
            elif path.suffix == ".png" and path.name.endswith("_mask.png"):
                mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 127
                reduce = _blocks(mask, factor).any(axis=(1, 3)) if "edge" in path.name else _blocks(mask, factor).mean(axis=(1, 3)) > 0.5
                cv2.imwrite(str(target), np.where(reduce, 255, 0).astype(np.uint8))
            else:
                shutil.copy2(path, target)
    write_text_atomic(out / "transforms.json", json.dumps(meta, indent=2))
    return out


def _downscaled_shape(frame: dict, meta: dict, source: Path, factor: int) -> Tuple[int, int]:
    """(H, W) of a frame's downscaled image: its size (frame, top level, or the file's header) // factor."""
    width, height = frame.get("w", meta.get("w")), frame.get("h", meta.get("h"))
    if width is None or height is None:
        import PIL.Image

        with PIL.Image.open(source) as image:
            width, height = image.size
    return int(height) // factor, int(width) // factor


def _scale_intrinsics(entry: dict, factor: int) -> None:
    for key in ("fl_x", "fl_y", "cx", "cy"):
        if key in entry:
            entry[key] = float(entry[key]) / factor
    for key in ("w", "h"):
        if key in entry:
            entry[key] = int(entry[key]) // factor


# ---------------------------------------------------------------------------------------------
# comparison with ground truth


@dataclass(kw_only=True)
class CompareConfig:
    """Compare a processed data set with the true poses and lights (synthetic captures)."""

    data: Path
    """Processed data set (folder or transforms.json)."""
    truth: Path
    """Ground truth: a fluonerf-synth data set (folder or transforms.json) or a synthetic capture's truth.json."""
    output: Optional[Path] = None
    """Also write the comparison as JSON here."""


def _load_truth(path: Path) -> Tuple[Dict[str, np.ndarray], Dict[str, np.ndarray]]:
    """True camera-to-world (OpenGL) and light coefficients by image file name."""
    path = Path(path)
    if path.is_dir():
        path = path / "transforms.json"
    meta = json.loads(path.read_text())
    if "cameras" in meta and "frames" not in meta:  # truth.json of a synthetic capture
        cameras = {n: np.asarray(c, float) for n, c in meta["cameras"].items()}
        lights = {n: np.asarray(c, float) for n, c in meta.get("coefficients", {}).items()}
        if not lights and "lights" in meta:
            primaries = meta["primaries"]
            for name, on in meta["lights"].items():
                if all(k in primaries for k in on):
                    lights[name] = np.array([on.get(p, 0.0) for p in primaries])
        return cameras, lights
    from fluonerf_ns.lights.context import LightContext, load_primary_spectra
    from fluonerf_ns.lights.spec import resolve_light
    from fluonerf_ns.spectra.fitting import LightFitConfig

    data_dir = path.parent
    primaries = meta["primaries"]
    exact = {}
    test_lights = data_dir / "ground_truth" / "test_lights.json"
    if test_lights.is_file():
        exact = {k: v["coefficients"] for k, v in json.loads(test_lights.read_text()).items() if v.get("coefficients") is not None}
    spectra = load_primary_spectra(meta, primaries, data_dir, path)
    cameras, lights = {}, {}
    for index, frame in enumerate(meta["frames"]):
        name = Path(frame["file_path"]).name
        cameras[name] = np.asarray(frame["transform_matrix"], float)
        light_name = frame.get("light_name")
        if light_name in exact:
            lights[name] = np.asarray(exact[light_name], float)
        else:
            lights[name], _ = resolve_light(frame["light"], LightContext(tuple(primaries), spectra, LightFitConfig()), data_dir, f"{path}: frame {index}")
    return cameras, lights


def compare_datasets(data: Path, truth: Path) -> Dict[str, object]:
    """Pose errors after a similarity alignment, and light coefficient errors, frame by frame (matched by file name)."""
    data = Path(data)
    transforms = data / "transforms.json" if data.is_dir() else data
    if not transforms.is_file():
        raise ProcessError(f"{transforms}: not found")
    truth_file = Path(truth) / "transforms.json" if Path(truth).is_dir() else Path(truth)
    if not truth_file.is_file():
        raise ProcessError(f"{truth_file}: not found")
    meta = json.loads(transforms.read_text())
    true_cameras, true_lights = _load_truth(truth)
    estimated, true, names = [], [], []
    coefficient_errors: Dict[str, float] = {}
    for frame in meta["frames"]:
        name = Path(frame["file_path"]).name
        if name in true_cameras:
            estimated.append(np.asarray(frame["transform_matrix"], float))
            true.append(true_cameras[name])
            names.append(name)
        light = frame.get("light")
        if isinstance(light, list) and name in true_lights:
            a, b = np.asarray(light, float), true_lights[name]
            coefficient_errors[name] = float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12))
    result: Dict[str, object] = {"frames": len(meta["frames"]), "matched_poses": len(names)}
    if len(names) >= 3:
        errors = pose_errors(estimated, true)
        errors["per_camera"] = dict(zip(names, zip(errors.pop("per_camera_rotation_deg"), errors.pop("per_camera_position"))))
        result["poses"] = errors
    if coefficient_errors:
        values = np.array(list(coefficient_errors.values()))
        result["coefficients"] = {
            "frames": len(values),
            "relative_error": {"mean": float(values.mean()), "max": float(values.max())},
            "per_frame": coefficient_errors,
        }
    return result


def compare_main(config: CompareConfig) -> Dict[str, object]:
    result = compare_datasets(config.data, config.truth)
    poses = result.get("poses")
    if poses:
        print(
            f"poses ({poses['num_cameras']} cameras): rotation error mean {poses['rotation_error_deg']['mean']:.3f}°, "
            f"max {poses['rotation_error_deg']['max']:.3f}°; position error mean "
            f"{poses['position_error_relative']['mean']:.3%}, max {poses['position_error_relative']['max']:.3%} of the scene size "
            f"({poses['scene_size']:.3g})"
        )
    coefficients = result.get("coefficients")
    if coefficients:
        print(
            f"light coefficients ({coefficients['frames']} frames): relative error mean "
            f"{coefficients['relative_error']['mean']:.3%}, max {coefficients['relative_error']['max']:.3%}"
        )
    if config.output is not None:
        Path(config.output).write_text(json.dumps(result, indent=2))
    return result
