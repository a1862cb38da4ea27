"""Dataparsers of the baselines: the same fluonerf data format, read from the baseline's own
transforms file (``transforms_wnerf.json`` / ``transforms_rgbnerf.json`` written by
``fluonerf-synth --baselines``) when ``--data`` names a folder that has one."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional, Tuple, Type

from nerfstudio.data.dataparsers.nerfstudio_dataparser import Nerfstudio
from nerfstudio.utils.rich_utils import CONSOLE

from fluonerf_ns.baselines.white_balance import translate_to_channel_primaries
from fluonerf_ns.dataparsers.fluonerf_dataparser import (
    FluoNeRFDataParser,
    FluoNeRFDataParserConfig,
    attach_lights,
    check_splits,
    parse_lights,
)


def resolve_transforms(data: Path, transforms_name: str) -> Path:
    """The transforms file to read: ``data`` itself if it is a .json, else ``data/transforms_name``
    when it exists, else ``data/transforms.json``."""
    data = Path(data)
    if data.suffix == ".json":
        return data
    if transforms_name and (data / transforms_name).is_file():
        return data / transforms_name
    return data / "transforms.json"


class _TransformsFileMixin:
    """Reads ``config.transforms_name`` from a data folder instead of transforms.json."""

    config: FluoNeRFDataParserConfig

    def _transforms_file(self) -> Tuple[Path, Path]:
        path = resolve_transforms(self.config.data, getattr(self.config, "transforms_name", ""))
        return path, path.parent

    @contextlib.contextmanager
    def _reading(self, path: Path) -> Iterator[None]:
        """nerfstudio's parser reads ``config.data``: point it at the chosen file for the call."""
        original = self.config.data
        self.config.data = path
        try:
            yield
        finally:
            self.config.data = original


@dataclass
class RGBNeRFDataParserConfig(FluoNeRFDataParserConfig):
    """fluonerf-data, reading transforms_rgbnerf.json (R, G, B / one of three LEDs per frame) when present."""

    _target: Type = field(default_factory=lambda: RGBNeRFDataParser)
    transforms_name: str = "transforms_rgbnerf.json"
    """File read when --data is a folder that has it (else transforms.json)."""


class RGBNeRFDataParser(_TransformsFileMixin, FluoNeRFDataParser):
    """The fluonerf dataparser on the RGB-NeRF training set."""

    config: RGBNeRFDataParserConfig

    def _generate_dataparser_outputs(self, split="train"):
        path, _ = self._transforms_file()
        if path.name != self.config.transforms_name:
            CONSOLE.log(f"[yellow]RGB-NeRF: no {self.config.transforms_name} in {self.config.data}; reading {path.name}")
        with self._reading(path):
            return super()._generate_dataparser_outputs(split)


@dataclass
class WNeRFDataParserConfig(FluoNeRFDataParserConfig):
    """A data set whose frames' lights become white-balance gains (three 'channel primaries').

    Accepts any number of primaries (one, e.g. ``"primaries": ["W"]``, is enough). Every frame's
    light must be known as a spectrum: a spectrum file, a named light, or a primary name /
    coefficients together with ``primary_spectra``.
    """

    _target: Type = field(default_factory=lambda: WNeRFDataParser)
    transforms_name: str = "transforms_wnerf.json"
    """File read when --data is a folder that has it (else transforms.json)."""
    camera: Optional[str] = None
    """Camera (colour-science name) whose responses set the gains; default: the data set's (see docs/benchmark.md)."""
    white_light: Optional[str] = None
    """Named light (e.g. D65) to take as the white reference instead of the training frames' mean light."""


class WNeRFDataParser(_TransformsFileMixin, FluoNeRFDataParser):
    """Reads a data set for W-NeRF: per-frame gains instead of primary coefficients."""

    config: WNeRFDataParserConfig

    def _generate_dataparser_outputs(self, split="train"):
        meta, transforms_file, data_dir = self._read_transforms()
        translated, white_balance = translate_to_channel_primaries(
            meta, data_dir, transforms_file, camera=self.config.camera, white_light=self.config.white_light
        )
        CONSOLE.log(
            f"W-NeRF: white reference '{white_balance['white_name']}', camera '{white_balance['camera']}' "
            f"({white_balance['camera_source']})"
        )
        lights = parse_lights(translated, data_dir, transforms_file)
        split_source = check_splits(meta, transforms_file, [f["file_path"] for f in meta["frames"]], self.config.eval_mode)
        with self._reading(transforms_file):
            outputs = Nerfstudio._generate_dataparser_outputs(self, split_source.get(split, split))
        attach_lights(self, outputs, lights, data_dir, set(translated.get("train_filenames", [])))
        outputs.metadata["fluonerf"]["white_balance"] = white_balance
        return outputs


