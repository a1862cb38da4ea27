"""Dataparser ``fluonerf-data``: nerfstudio-data plus the light each frame was taken under.

Each frame's C primary coefficients go into the cameras' metadata as ``primary_coeffs``, so
every ray nerfstudio generates carries its own light. The whole file is validated before
anything is returned, so a malformed data set fails before training starts, with an error
naming the file, the frame and the field.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional, Tuple, Type, Union, get_args, get_origin, get_type_hints

import numpy as np
import torch

from nerfstudio.data.dataparsers.nerfstudio_dataparser import Nerfstudio, NerfstudioDataParserConfig
from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from nerfstudio.utils.rich_utils import CONSOLE
from rich.markup import escape

from fluonerf_ns.data.image_io import default_encoding, image_header
from fluonerf_ns.lights.context import LightContext, load_primary_spectra
from fluonerf_ns.lights.errors import FluoNeRFDataError, where
from fluonerf_ns.lights.names import COEFFS_KEY, check_light_output_names
from fluonerf_ns.lights.numbers import float32_number
from fluonerf_ns.lights.spec import resolve_light
from fluonerf_ns.spectra.camera import camera_sensitivities
from fluonerf_ns.spectra.fitting import LightFitConfig



@dataclass
class FluoNeRFDataParserConfig(NerfstudioDataParserConfig):
    """nerfstudio-data with per-frame light coefficients."""

    _target: Type = field(default_factory=lambda: FluoNeRFDataParser)
    eval_mode: Literal["fraction", "filename", "interval", "all"] = "filename"
    """How to split train/eval; 'filename' uses the data set's train/val/test_filenames when present."""
    light_fit: Optional[LightFitConfig] = None
    """Override the data set's 'light_fit' for lights given as spectra."""


@dataclass
class ParsedLights:
    """Everything the dataparser learned about the lights of a data set."""

    primaries: List[str]
    coeffs_by_file: Dict[str, np.ndarray]
    primary_spectra: Optional[np.ndarray]
    image_encoding: str
    saturation_level: float
    light_names_by_file: Dict[str, str]
    viewing_coeffs: np.ndarray
    relight_coeffs: Dict[str, np.ndarray]
    fit_config: LightFitConfig


def _check_fit_option(name: str, value: Any, kind: Any, context: str) -> None:
    """One ``light_fit`` option against its LightFitConfig type; numbers finite and non-negative."""
    origin, args = get_origin(kind), get_args(kind)
    if origin is Union:  # Optional[...]
        if value is None and type(None) in args:
            return
        kind = next(a for a in args if a is not type(None))
        origin, args = get_origin(kind), get_args(kind)
    if origin is Literal:
        if value not in args:
            raise FluoNeRFDataError.at(context, f"expected one of {list(args)}, got {value!r}")
    elif kind is bool:
        if not isinstance(value, bool):
            raise FluoNeRFDataError.at(context, f"expected true or false, got {value!r}")
    elif kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and not isinstance(value, int)):
            raise FluoNeRFDataError.at(context, f"expected a number, got {value!r}")
        number = float32_number(value, context, f"'{name}'")
        if name.endswith("_nm") and number <= 0:
            raise FluoNeRFDataError.at(context, f"'{name}' must be positive (nm), got {value!r}")
    elif kind is str and not isinstance(value, str):
        raise FluoNeRFDataError.at(context, f"expected a string, got {value!r}")


def check_fit_config(options: Dict[str, Any], transforms_file: Path, source: str = "light_fit") -> LightFitConfig:
    """``light_fit`` options, type- and range-checked (and the camera known) before any fit."""
    hints = get_type_hints(LightFitConfig)
    known = [f.name for f in dataclasses.fields(LightFitConfig)]
    for name, value in options.items():
        context = where(transforms_file, None, f"{source}.{name}")
        if name not in known:
            raise FluoNeRFDataError.at(context, f"unknown option; the options are {known}")
        _check_fit_option(name, value, hints[name], context)
    try:
        config = LightFitConfig(**options)
    except ValueError as error:  # the fit's own range checks (LightFitConfig.__post_init__)
        raise FluoNeRFDataError.at(where(transforms_file, None, source), str(error)) from None
    try:
        camera_sensitivities(config.camera)
    except ValueError as error:
        raise FluoNeRFDataError.at(where(transforms_file, None, f"{source}.camera"), str(error)) from None
    return config


def _fit_config(meta: dict, transforms_file: Path, override: Optional[LightFitConfig]) -> LightFitConfig:
    if override is not None:
        options = {f.name: getattr(override, f.name) for f in dataclasses.fields(LightFitConfig)}
        return check_fit_config(options, transforms_file, "--pipeline.datamanager.dataparser.light-fit")
    options = meta.get("light_fit", {})
    if not isinstance(options, dict):
        raise FluoNeRFDataError.at(where(transforms_file, None, "light_fit"), "expected an object")
    return check_fit_config(options, transforms_file)


SPLITS = ("train", "val", "test")


def check_splits(meta: dict, transforms_file: Path, file_paths: List[str], eval_mode: str) -> Dict[str, str]:
    """Validate the split lists; returns, per split, whose list nerfstudio should read for it.

    The rule (docs/data_format.md): with no list at all, ``eval_mode`` splits; with any list,
    ``train_filenames`` is required and non-empty; an empty or missing ``val_filenames`` means
    "validate on the test frames" (and an empty or missing ``test_filenames`` the reverse); at
    least one of them must name a frame; no frame may be both a training and a test frame.
    """
    given = {split: meta[f"{split}_filenames"] for split in SPLITS if f"{split}_filenames" in meta}
    if not given:
        if eval_mode == "filename":
            unnamed = [(i, p) for i, p in enumerate(file_paths) if not any(w in Path(p).name for w in ("train", "eval"))]
            if unnamed:
                index, path = unnamed[0]
                raise FluoNeRFDataError.at(
                    where(transforms_file, None, "train_filenames"),
                    "no train/val/test_filenames, and eval_mode 'filename' needs 'train' or 'eval' in every file name "
                    f"(frame {index}: {path}); list the splits, or pass "
                    "--pipeline.datamanager.dataparser.eval-mode fraction|interval|all",
                )
        return {split: split for split in SPLITS}
    known = {str(Path(p)): i for i, p in enumerate(file_paths)}
    members: Dict[str, Dict[str, int]] = {}
    for split, names in given.items():
        field_name = f"{split}_filenames"
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise FluoNeRFDataError.at(where(transforms_file, None, field_name), f"expected a list of file paths, got {names!r}")
        members[split] = {}
        for position, name in enumerate(names):
            context = where(transforms_file, None, f"{field_name}[{position}]")
            key = str(Path(name))
            if key not in known:
                raise FluoNeRFDataError.at(context, f"{name!r} is no frame's file_path")
            if key in members[split]:
                raise FluoNeRFDataError.at(context, f"{name!r} is listed twice (also at [{members[split][key]}])")
            members[split][key] = position
    if "train" not in members:
        raise FluoNeRFDataError.at(
            where(transforms_file, None, "train_filenames"),
            f"missing, while {sorted(f'{s}_filenames' for s in members)} are given: list the training frames too",
        )
    if not members["train"]:
        raise FluoNeRFDataError.at(where(transforms_file, None, "train_filenames"), "empty: no frame to train on")
    leaked = [key for key in members.get("test", {}) if key in members["train"]]
    if leaked:
        key = leaked[0]
        raise FluoNeRFDataError.at(
            where(transforms_file, known[key], "test_filenames", key),
            f"{key!r} is also in train_filenames: a test frame the model trained on measures nothing "
            f"({len(leaked)} such frame(s))",
        )
    has_val, has_test = bool(members.get("val")), bool(members.get("test"))
    if not has_val and not has_test:
        raise FluoNeRFDataError.at(
            where(transforms_file, None, "test_filenames"), "val_filenames and test_filenames are both empty or missing: no frame to evaluate on"
        )
    return {"train": "train", "val": "val" if has_val else "test", "test": "test" if has_test else "val"}


def _declared_size(meta: dict, frame: dict) -> Tuple[Optional[int], Optional[int]]:
    """The (w, h) a frame declares, its own or the data set's."""
    return frame.get("w", meta.get("w")), frame.get("h", meta.get("h"))


def check_image(meta: dict, frame: dict, image_path: Path, context: str) -> int:
    """The frame's image exists, is not truncated and has the declared size; returns its bit depth."""
    if not image_path.is_file():
        raise FluoNeRFDataError.at(context, f"image {image_path} not found")
    try:
        header = image_header(image_path)
    except (ValueError, OSError) as error:
        raise FluoNeRFDataError.at(context, str(error)) from None
    width, height = _declared_size(meta, frame)
    for name, declared, actual in (("w", width, header.width), ("h", height, header.height)):
        if declared is None:
            raise FluoNeRFDataError.at(context, f"no '{name}' for this frame (neither its own nor the data set's)")
        if isinstance(declared, bool) or not isinstance(declared, (int, float)) or declared != actual:
            source = "the frame's" if name in frame else "the data set's"
            raise FluoNeRFDataError.at(
                context,
                f"{image_path} is {header.width}x{header.height} pixels but {source} w x h is {width}x{height}",
            )
    return header.bit_depth


def parse_lights(
    meta: dict, data_dir: Path, transforms_file: Path, fit_override: Optional[LightFitConfig] = None
) -> ParsedLights:
    """Validate the light-related fields of a transforms.json and resolve every frame's light."""
    if not isinstance(meta, dict):
        raise FluoNeRFDataError.at(transforms_file, f"expected a JSON object, got {type(meta).__name__}")
    primaries = meta.get("primaries")
    context = where(transforms_file, None, "primaries")
    if not isinstance(primaries, list) or not all(isinstance(p, str) and p for p in primaries):
        raise FluoNeRFDataError.at(context, f"expected a list of primary light names, got {primaries!r}")
    if len(primaries) < 3:
        raise FluoNeRFDataError.at(context, f"need at least 3 primaries, got {len(primaries)}")
    if len(set(primaries)) != len(primaries):
        raise FluoNeRFDataError.at(context, f"primary names repeat: {primaries}")
    primary_spectra = load_primary_spectra(meta, primaries, data_dir, transforms_file)
    fit_config = _fit_config(meta, transforms_file, fit_override)
    lights = LightContext(tuple(primaries), primary_spectra, fit_config)

    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise FluoNeRFDataError.at(where(transforms_file, None, "frames"), "expected a non-empty list")

    encoding = meta.get("image_encoding")
    if encoding is not None and encoding not in ("linear", "srgb"):
        raise FluoNeRFDataError.at(
            where(transforms_file, None, "image_encoding"), f"expected 'linear' or 'srgb', got {encoding!r}"
        )
    saturation_level = meta.get("saturation_level", 0.999)
    if isinstance(saturation_level, bool) or not isinstance(saturation_level, (int, float)) or not 0 < saturation_level <= 1:
        raise FluoNeRFDataError.at(where(transforms_file, None, "saturation_level"), "expected a number in (0, 1]")

    coeffs_by_file: Dict[str, np.ndarray] = {}
    names_by_file: Dict[str, str] = {}
    first_index: Dict[str, int] = {}
    depths: Dict[int, Tuple[int, str]] = {}
    fits = []
    for index, frame in enumerate(frames):
        file_path = frame.get("file_path") if isinstance(frame, dict) else None
        if not isinstance(file_path, str) or not file_path:
            raise FluoNeRFDataError.at(where(transforms_file, index, "file_path"), "missing")
        key = str(Path(file_path))
        context = where(transforms_file, index, "file_path", file_path)
        if key in first_index:
            raise FluoNeRFDataError.at(
                context, f"frame {first_index[key]} has the same file_path: every frame needs its own image"
            )
        first_index[key] = index
        depth = check_image(meta, frame, data_dir / file_path, context)
        depths.setdefault(depth, (index, file_path))
        if len(depths) > 1:
            (depth_a, (index_a, path_a)), (depth_b, (index_b, path_b)) = list(depths.items())[:2]
            raise FluoNeRFDataError.at(
                context,
                f"mixed image encodings: frame {index_a} ({path_a}) is {depth_a}-bit, "
                f"frame {index_b} ({path_b}) is {depth_b}-bit",
            )
        if "light" not in frame:
            raise FluoNeRFDataError.at(where(transforms_file, index, "light", file_path), "missing")
        light_context = where(transforms_file, index, "light", file_path)
        coeffs, fit = resolve_light(frame["light"], lights, data_dir, light_context)
        if fit is not None:
            fits.append((frame.get("light_name", file_path), fit))
        coeffs_by_file[key] = coeffs
        light = frame["light"]
        names_by_file[key] = frame.get("light_name") or (light if isinstance(light, str) else "custom")

    if encoding is None:
        encoding = default_encoding(next(iter(depths)))
    for name, fit in fits[:1] + [f for f in fits[1:] if f[1].warnings]:
        CONSOLE.log(f"[dim]light fit {escape(str(name))}: {fit.summary()}")

    viewing_context = where(transforms_file, None, "viewing_light")
    if "viewing_light" in meta:
        viewing_coeffs, _ = resolve_light(meta["viewing_light"], lights, data_dir, viewing_context)
    else:
        viewing_coeffs = np.full(len(primaries), 1.0 / len(primaries))  # the average training light
    relight_coeffs = {}
    relight = meta.get("relight_lights", {})
    if not isinstance(relight, dict):
        raise FluoNeRFDataError.at(where(transforms_file, None, "relight_lights"), "expected an object of name: light")
    check_light_output_names(list(relight), where(transforms_file, None, "relight_lights"))
    for name, light in relight.items():
        relight_coeffs[name], _ = resolve_light(light, lights, data_dir, where(transforms_file, None, f"relight_lights.{name}"))
    return ParsedLights(
        primaries=primaries,
        coeffs_by_file=coeffs_by_file,
        primary_spectra=primary_spectra,
        image_encoding=encoding,
        saturation_level=float(saturation_level),
        light_names_by_file=names_by_file,
        viewing_coeffs=viewing_coeffs,
        relight_coeffs=relight_coeffs,
        fit_config=fit_config,
    )


def coeff_scale(coeffs: np.ndarray) -> np.ndarray:
    """Per-primary median of the non-zero coefficients [N, C] (1 where a primary is never on).

    The model divides by it so that its heads learn radiance at O(1) whatever the lights' units.
    """
    scale = np.ones(coeffs.shape[1])
    for c in range(coeffs.shape[1]):
        nonzero = coeffs[:, c][coeffs[:, c] > 0]
        if len(nonzero):
            scale[c] = float(np.median(nonzero))
    return scale


def light_metadata(lights: ParsedLights, scale_coeffs: np.ndarray, light_names: List[str]) -> dict:
    """The ``fluonerf`` entry of the dataparser outputs' metadata, which the models read."""
    return {
        "primaries": lights.primaries,
        "primary_spectra": None if lights.primary_spectra is None else lights.primary_spectra.tolist(),
        "image_encoding": lights.image_encoding,
        "saturation_level": lights.saturation_level,
        "viewing_coeffs": lights.viewing_coeffs.tolist(),
        "relight_coeffs": {k: v.tolist() for k, v in lights.relight_coeffs.items()},
        "coeff_scale": coeff_scale(scale_coeffs).tolist(),
        "light_names": light_names,
        "light_fit": lights.fit_config,
    }


def attach_lights(parser: Nerfstudio, outputs, lights: ParsedLights, data_dir: Path, train_files=None) -> None:
    """Per-frame coefficients into the cameras' metadata and the light summary into the outputs'
    metadata (shared by all fluonerf dataparsers). ``train_files``: the frames whose coefficients set
    the per-primary scale (all frames when None)."""
    by_resolved = {parser._get_fname(Path(n), data_dir): c for n, c in lights.coeffs_by_file.items()}
    names_resolved = {parser._get_fname(Path(n), data_dir): n2 for n, n2 in lights.light_names_by_file.items()}
    coeffs = np.stack([by_resolved[Path(f)] for f in outputs.image_filenames])
    outputs.cameras.metadata = dict(outputs.cameras.metadata or {})
    outputs.cameras.metadata[COEFFS_KEY] = torch.from_numpy(coeffs.astype(np.float32))
    train = [c for n, c in lights.coeffs_by_file.items() if not train_files or n in train_files]
    outputs.metadata["fluonerf"] = light_metadata(
        lights, np.stack(train), [names_resolved[Path(f)] for f in outputs.image_filenames]
    )


@dataclass
class FluoNeRFDataParser(Nerfstudio):
    """Reads a fluonerf data set (see docs/data_format.md)."""

    config: FluoNeRFDataParserConfig

    def _transforms_file(self) -> Tuple[Path, Path]:
        if self.config.data.suffix == ".json":
            return self.config.data, self.config.data.parent
        return self.config.data / "transforms.json", self.config.data

    def _read_transforms(self) -> Tuple[dict, Path, Path]:
        """The data set's transforms.json, parsed: (meta, its path, the data directory)."""
        transforms_file, data_dir = self._transforms_file()
        if not transforms_file.is_file():
            raise FluoNeRFDataError.at(transforms_file, "not found")
        try:
            meta = json.loads(transforms_file.read_text())
        except json.JSONDecodeError as error:
            raise FluoNeRFDataError.at(transforms_file, f"not valid JSON ({error})") from None
        return meta, transforms_file, data_dir

    def _generate_dataparser_outputs(self, split="train"):
        meta, transforms_file, data_dir = self._read_transforms()
        lights = parse_lights(meta, data_dir, transforms_file, self.config.light_fit)
        split_source = check_splits(meta, transforms_file, [f["file_path"] for f in meta["frames"]], self.config.eval_mode)
        source = split_source.get(split, split)
        if source != split:
            CONSOLE.log(f"{escape(str(transforms_file))}: no {split}_filenames; the {split} split uses the {source} frames")
        outputs = super()._generate_dataparser_outputs(source)

        attach_lights(self, outputs, lights, data_dir)
        return outputs


fluonerf_dataparser = DataParserSpecification(
    config=FluoNeRFDataParserConfig(), description="nerfstudio-data with per-frame light coefficients (fluonerf)"
)
