"""Dataparser ``fluonerf-data``: nerfstudio-data plus the light each frame was taken under.

Each frame's C primary coefficients go into the cameras' metadata as ``primary_coeffs``, so
every ray nerfstudio generates carries its own light. The whole file is validated before
anything is returned, so a malformed data set fails before training starts, with an error
naming the file, the frame and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Literal, Optional, Tuple, Type

import numpy as np
import torch

from nerfstudio.data.dataparsers.nerfstudio_dataparser import Nerfstudio, NerfstudioDataParserConfig
from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from nerfstudio.utils.rich_utils import CONSOLE

from fluonerf_ns.data.image_io import default_encoding, image_bit_depth
from fluonerf_ns.data.light_spec import (
    FluoNeRFDataError,
    load_primary_spectra,
    resolve_light,
    where,
)
from fluonerf_ns.spectra.fitting import LightFitConfig

COEFFS_KEY = "primary_coeffs"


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


def _fit_config(meta: dict, transforms_file: Path, override: Optional[LightFitConfig]) -> LightFitConfig:
    if override is not None:
        return override
    options = meta.get("light_fit", {})
    if not isinstance(options, dict):
        raise FluoNeRFDataError(f"{where(transforms_file, None, 'light_fit')}: expected an object")
    try:
        return LightFitConfig(**options)
    except (TypeError, ValueError) as error:
        raise FluoNeRFDataError(f"{where(transforms_file, None, 'light_fit')}: {error}") from None


def parse_lights(
    meta: dict, data_dir: Path, transforms_file: Path, fit_override: Optional[LightFitConfig] = None
) -> ParsedLights:
    """Validate the light-related fields of a transforms.json and resolve every frame's light."""
    primaries = meta.get("primaries")
    context = where(transforms_file, None, "primaries")
    if not isinstance(primaries, list) or not all(isinstance(p, str) and p for p in primaries):
        raise FluoNeRFDataError(f"{context}: expected a list of primary light names, got {primaries!r}")
    if len(primaries) < 3:
        raise FluoNeRFDataError(f"{context}: need at least 3 primaries, got {len(primaries)}")
    if len(set(primaries)) != len(primaries):
        raise FluoNeRFDataError(f"{context}: primary names repeat: {primaries}")
    primary_spectra = load_primary_spectra(meta, primaries, data_dir, transforms_file)
    fit_config = _fit_config(meta, transforms_file, fit_override)

    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise FluoNeRFDataError(f"{where(transforms_file, None, 'frames')}: expected a non-empty list")

    encoding = meta.get("image_encoding")
    if encoding is not None and encoding not in ("linear", "srgb"):
        raise FluoNeRFDataError(
            f"{where(transforms_file, None, 'image_encoding')}: expected 'linear' or 'srgb', got {encoding!r}"
        )
    saturation_level = meta.get("saturation_level", 0.999)
    if not isinstance(saturation_level, (int, float)) or not 0 < saturation_level <= 1:
        raise FluoNeRFDataError(f"{where(transforms_file, None, 'saturation_level')}: expected a number in (0, 1]")

    coeffs_by_file: Dict[str, np.ndarray] = {}
    names_by_file: Dict[str, str] = {}
    depths: Dict[int, Tuple[int, str]] = {}
    fits = []
    for index, frame in enumerate(frames):
        file_path = frame.get("file_path") if isinstance(frame, dict) else None
        if not isinstance(file_path, str):
            raise FluoNeRFDataError(f"{where(transforms_file, index, 'file_path')}: missing")
        image_path = data_dir / file_path
        if not image_path.is_file():
            raise FluoNeRFDataError(f"{where(transforms_file, index, 'file_path', file_path)}: image {image_path} not found")
        try:
            depth = image_bit_depth(image_path)
        except ValueError as error:
            raise FluoNeRFDataError(f"{where(transforms_file, index, 'file_path', file_path)}: {error}") from None
        depths.setdefault(depth, (index, file_path))
        if len(depths) > 1:
            (depth_a, (index_a, path_a)), (depth_b, (index_b, path_b)) = list(depths.items())[:2]
            raise FluoNeRFDataError(
                f"{where(transforms_file, index, 'file_path', file_path)}: mixed image encodings: frame {index_a} "
                f"({path_a}) is {depth_a}-bit, frame {index_b} ({path_b}) is {depth_b}-bit"
            )
        if "light" not in frame:
            raise FluoNeRFDataError(f"{where(transforms_file, index, 'light', file_path)}: missing")
        light_context = where(transforms_file, index, "light", file_path)
        coeffs, fit = resolve_light(frame["light"], primaries, primary_spectra, data_dir, light_context, fit_config)
        if fit is not None:
            fits.append((frame.get("light_name", file_path), fit))
        key = str(Path(file_path))
        coeffs_by_file[key] = coeffs
        light = frame["light"]
        names_by_file[key] = frame.get("light_name") or (light if isinstance(light, str) else "custom")

    if encoding is None:
        encoding = default_encoding(next(iter(depths)))
    for name, fit in fits[:1] + [f for f in fits[1:] if f[1].warnings]:
        CONSOLE.log(f"[dim]light fit {name}: {fit.summary()}")

    viewing_context = where(transforms_file, None, "viewing_light")
    if "viewing_light" in meta:
        viewing_coeffs, _ = resolve_light(meta["viewing_light"], primaries, primary_spectra, data_dir, viewing_context, fit_config)
    else:
        viewing_coeffs = np.full(len(primaries), 1.0 / len(primaries))  # the average training light
    relight_coeffs = {}
    relight = meta.get("relight_lights", {})
    if not isinstance(relight, dict):
        raise FluoNeRFDataError(f"{where(transforms_file, None, 'relight_lights')}: expected an object of name: light")
    for name, light in relight.items():
        relight_coeffs[name], _ = resolve_light(
            light, primaries, primary_spectra, data_dir, where(transforms_file, None, f"relight_lights.{name}"), fit_config
        )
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
            raise FluoNeRFDataError(f"{transforms_file}: not found")
        try:
            meta = json.loads(transforms_file.read_text())
        except json.JSONDecodeError as error:
            raise FluoNeRFDataError(f"{transforms_file}: not valid JSON ({error})") from None
        return meta, transforms_file, data_dir

    def _generate_dataparser_outputs(self, split="train"):
        meta, transforms_file, data_dir = self._read_transforms()
        lights = parse_lights(meta, data_dir, transforms_file, self.config.light_fit)

        outputs = super()._generate_dataparser_outputs(split)

        attach_lights(self, outputs, lights, data_dir)
        return outputs


fluonerf_dataparser = DataParserSpecification(
    config=FluoNeRFDataParserConfig(), description="nerfstudio-data with per-frame light coefficients (fluonerf)"
)
