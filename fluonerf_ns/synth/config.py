"""Configuration of ``fluonerf-synth`` (a tyro dataclass, like nerfstudio's script configs)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal, Optional, Tuple

from fluonerf_ns.rigs import DEFAULT_RIG, RigName
from fluonerf_ns.spectra.camera import DEFAULT_CAMERA
from fluonerf_ns.spectra.lights import DEFAULT_DISPLAY
from fluonerf_ns.synth.scenes import SceneName


@dataclass
class SynthConfig:
    """Render a synthetic fluorescent scene, exactly, into a fluonerf data set."""

    scene: SceneName = "cube-and-ball"
    """Named scene (woodwork is purely reflective)."""
    rig: RigName = DEFAULT_RIG
    """Capture rig (``fluonerf_ns.rigs``): a colour display (primaries C, M, Y) or an LED light stage (12 narrow-band LEDs)."""
    output_dir: Optional[Path] = None
    """Where to write the data set; default data/fluonerf-synth/<scene>-<rig>."""
    resolution: int = 128
    """Image width and height in pixels."""
    num_train_views: int = 60
    """Training viewpoints."""
    num_test_views: int = 4
    """Held-out viewpoints; each is rendered under every test light."""
    protocol: Literal["round-robin", "all"] = "round-robin"
    """'round-robin': one primary per training viewpoint, cycling (the paper's); 'all': every primary at every training viewpoint."""
    seed: int = 0
    """Seed of camera placement and textures."""
    samples_per_side: int = 2
    """Sub-pixel samples per side (s × s box-filtered samples per pixel, antialiasing)."""
    fov_deg: float = 35.0
    """Horizontal field of view."""
    camera: str = DEFAULT_CAMERA
    """Camera whose spectral sensitivities (colour-science) make the RGB images."""
    materials: Literal["auto", "parametric", "bispectral", "dyes"] = "auto"
    """Fluorescent materials: parametric Gaussian fluorophores, measured BFC files, or dye CSVs; 'auto': bispectral when --bispectral-dir is given, dyes when --fluorophore-dir is given, else parametric."""
    bispectral_dir: Optional[Path] = None
    """Folder of BFC-450 files (e.g. ../shared/data/bispectral) for --materials bispectral."""
    fluorophore_dir: Optional[Path] = None
    """Folder of fluorophore CSVs (wavelength_nm,excitation,emission) for --materials dyes."""
    dye_quantum_yield: float = 0.5
    """Quantum yield given to dyes read from CSV files (the files carry none)."""
    display: str = DEFAULT_DISPLAY
    """Display (colour-science name) of the display rig."""
    filtered_lights: bool = False
    """Display rig: also test under the Munsell hues as D65 through filters (not in the primaries' span)."""
    extra_test_lights: Tuple[str, ...] = ()
    """More test lights: a rig light by name (display: R, G, B, ...) or a named light (A, D65, blackbody:3000,
    led:630), shone from the rig's emitters; named lights are scaled to the rig's white on a white reflector."""
    led_peaks_nm: Optional[Tuple[float, ...]] = None
    """Light stage: LED peaks; default: 12 chosen greedily from 16 candidates in 365..660 nm."""
    single_bulb: bool = False
    """Light stage: also test lights from a single bulb position (another spatial distribution)."""
    srgb: bool = False
    """Write 8-bit sRGB PNGs instead of 16-bit linear ones (ground truth stays linear float)."""
    headroom: float = 0.9
    """The brightest pixel of all frames is exposed to this fraction of full scale."""
    exposure_reference: Literal["all", "train"] = "all"
    """Frames the exposure is set from: 'all' (nothing clips) or 'train' (no training pixel clips; test frames may)."""
    num_val_frames: int = 4
    """Test frames also listed as validation frames."""
    baselines: bool = False
    """Also write transforms_wnerf.json (white light) and transforms_rgbnerf.json (R, G, B) training sets."""
    contact_sheet: bool = True
    """Write contact_sheet.png."""
    overwrite: bool = False
    """Replace an existing output folder."""
    progress: bool = True
    """Show progress bars."""

    def resolved_output_dir(self) -> Path:
        if self.output_dir is not None:
            return Path(self.output_dir)
        return Path("data") / "fluonerf-synth" / f"{self.scene}-{self.rig}"

    def resolved_materials(self) -> str:
        if self.materials != "auto":
            return self.materials
        if self.bispectral_dir is not None:
            return "bispectral"
        if self.fluorophore_dir is not None:
            return "dyes"
        return "parametric"

    def validate(self) -> None:
        """Raise ValueError naming the field for out-of-range settings."""
        checks = [
            (self.resolution >= 8, "resolution", "must be at least 8"),
            (self.num_train_views >= 1, "num_train_views", "must be at least 1"),
            (self.num_test_views >= 1, "num_test_views", "must be at least 1"),
            (1 <= self.samples_per_side <= 8, "samples_per_side", "must be in 1..8"),
            (1.0 < self.fov_deg < 170.0, "fov_deg", "must be in (1, 170)"),
            (0.0 < self.headroom <= 1.0, "headroom", "must be in (0, 1]"),
            (0.0 <= self.dye_quantum_yield <= 1.0, "dye_quantum_yield", "must be in [0, 1]"),
            (self.num_val_frames >= 0, "num_val_frames", "must be non-negative"),
        ]
        for ok, name, message in checks:
            if not ok:
                raise ValueError(f"SynthConfig.{name} = {getattr(self, name)!r}: {message}")
        kind = self.resolved_materials()
        if kind == "bispectral" and self.bispectral_dir is None:
            raise ValueError("SynthConfig.materials = 'bispectral' needs --bispectral-dir")
        if kind == "dyes" and self.fluorophore_dir is None:
            raise ValueError("SynthConfig.materials = 'dyes' needs --fluorophore-dir")

    def to_json(self) -> dict:
        data = asdict(self)
        for key, value in data.items():
            if isinstance(value, Path):
                data[key] = str(value)
            elif isinstance(value, tuple):
                data[key] = list(value)
        return data

    @classmethod
    def from_json(cls, data: dict) -> "SynthConfig":
        data = dict(data)
        for key in ("output_dir", "bispectral_dir", "fluorophore_dir"):
            if data.get(key) is not None:
                data[key] = Path(data[key])
        if data.get("led_peaks_nm") is not None:
            data["led_peaks_nm"] = tuple(data["led_peaks_nm"])
        data["extra_test_lights"] = tuple(data.get("extra_test_lights") or ())
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in data.items() if k in known})
