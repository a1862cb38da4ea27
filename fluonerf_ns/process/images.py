"""Captured photographs as linear camera values, and the checks superposition needs.

Superposition (the basis of FluoNeRF) only holds for linear camera values without clipping, so:

- 16-bit PNG, TIFF and EXR are read as linear, 8-bit PNG/JPEG as sRGB (decoded), unless told
  otherwise; a 16-bit PNG that carries a gamma or sRGB tag is reported;
- camera RAW files are demosaiced by rawpy (LibRaw) with gamma 1, no auto-brightening, no white
  balance and the camera's native colour space, and written as 16-bit linear PNGs;
- ``superposition_check`` compares an image under a sum of lights with the sum of the images under
  each (the direct test of linearity), under the linear and the sRGB hypotheses;
- pixels at the saturation level are counted (the dataparser masks them out of the loss).

``sfm_grey`` makes the grey copies structure from motion runs on: COLMAP's Rec.709 grey of a
blue-lit image is nearly black, so each image is grey-world normalised (its dark channels
dropped), given a perceptual gamma and contrast-stretched.
"""

from __future__ import annotations

import fnmatch
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from fluonerf_ns.data.image_io import image_bit_depth, read_linear_image, read_raw_image
from fluonerf_ns.spectra.srgb import srgb_to_linear
from fluonerf_ns.process.errors import ProcessError

RAW_SUFFIXES = frozenset(
    {".dng", ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2", ".orf", ".rw2", ".raf", ".pef",
     ".srw", ".raw", ".3fr", ".iiq", ".rwl", ".x3f", ".erf", ".kdc", ".mrw", ".mef", ".mos"}
)
PLAIN_SUFFIXES = frozenset({".png", ".tif", ".tiff", ".jpg", ".jpeg", ".exr"})
IMAGE_SUFFIXES = RAW_SUFFIXES | PLAIN_SUFFIXES


def is_raw(path: Path) -> bool:
    return Path(path).suffix.lower() in RAW_SUFFIXES


def find_images(folder: Path, include: Sequence[str] = ("*",), exclude: Sequence[str] = ()) -> List[Path]:
    """Image files of ``folder`` (not recursive), sorted, filtered by glob patterns on the file name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ProcessError(f"{folder}: image folder not found")
    paths = []
    for path in sorted(folder.iterdir()):
        if not path.is_file() or path.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        if not any(fnmatch.fnmatch(path.name, p) for p in include):
            continue
        if any(fnmatch.fnmatch(path.name, p) for p in exclude):
            continue
        paths.append(path)
    if not paths:
        raise ProcessError(
            f"{folder}: no images (looked for {', '.join(sorted(PLAIN_SUFFIXES))} and camera RAW files"
            + (f" matching {list(include)}" if tuple(include) != ("*",) else "") + ")"
        )
    return paths


# ---------------------------------------------------------------------------------------------
# encodings


def png_colour_chunks(path: Path) -> Dict[str, object]:
    """The colour-related chunks of a PNG before its image data: gAMA (as a float), sRGB, iCCP, cHRM."""
    found: Dict[str, object] = {}
    with open(path, "rb") as handle:
        if handle.read(8) != b"\x89PNG\r\n\x1a\n":
            return found
        while True:
            head = handle.read(8)
            if len(head) < 8:
                break
            length, kind = struct.unpack(">I4s", head)
            kind = kind.decode("latin-1")
            if kind in ("IDAT", "IEND"):
                break
            data = handle.read(length)
            handle.read(4)  # CRC
            if kind == "gAMA" and length == 4:
                found["gAMA"] = struct.unpack(">I", data)[0] / 100000.0
            elif kind in ("sRGB", "iCCP", "cHRM"):
                found[kind] = True
    return found


@dataclass
class EncodingReport:
    encoding: str
    """'linear' or 'srgb': how the images are decoded."""
    bit_depth: int
    """Bits per channel of the files (16 for RAW, converted to 16-bit PNG)."""
    raw: bool
    notes: List[str] = field(default_factory=list)


def resolve_encoding(paths: Sequence[Path], requested: str = "auto") -> EncodingReport:
    """Decide how the images are encoded (one encoding for all: the data format requires it)."""
    if requested not in ("auto", "linear", "srgb"):
        raise ProcessError(f"encoding must be 'auto', 'linear' or 'srgb', got {requested!r}")
    raw = [is_raw(p) for p in paths]
    if any(raw) and not all(raw):
        first_raw = paths[raw.index(True)]
        first_plain = paths[raw.index(False)]
        raise ProcessError(f"mixed camera RAW ({first_raw.name}) and plain images ({first_plain.name}): use one kind")
    notes: List[str] = []
    if all(raw):
        if requested == "srgb":
            raise ProcessError("camera RAW files are linear; --encoding srgb does not apply to them")
        return EncodingReport("linear", 16, True, ["camera RAW: demosaiced linearly by rawpy (gamma 1, no white balance, camera colour space)"])
    depths: Dict[int, Path] = {}
    for path in paths:
        try:
            depth = image_bit_depth(path)
        except ValueError as error:
            raise ProcessError(str(error)) from None
        depths.setdefault(depth, path)
    if len(depths) > 1:
        (a, pa), (b, pb) = list(depths.items())[:2]
        raise ProcessError(f"mixed bit depths: {pa.name} is {a}-bit, {pb.name} is {b}-bit; a data set has one encoding")
    depth = next(iter(depths))
    encoding = requested if requested != "auto" else ("srgb" if depth <= 8 else "linear")
    if depth <= 8 and encoding == "linear":
        notes.append("8-bit images read as linear (--encoding linear): only right for linear 8-bit exports")
    if depth <= 8 and encoding == "srgb":
        notes.append(
            "8-bit images decoded as sRGB; a camera's JPEG tone curve is not exactly sRGB: check superposition "
            "(--reference-white) or capture RAW/16-bit"
        )
    if encoding == "linear":
        tagged = []
        for path in paths:
            if path.suffix.lower() == ".png":
                chunks = png_colour_chunks(path)
                gamma = chunks.get("gAMA")
                if chunks.get("sRGB") or chunks.get("iCCP") or (gamma is not None and abs(float(gamma) - 1.0) > 0.01):
                    tagged.append((path.name, chunks))
        if tagged:
            name, chunks = tagged[0]
            notes.append(
                f"{len(tagged)} PNG(s) read as linear carry a colour tag (e.g. {name}: {sorted(chunks)}); if they are "
                "gamma-encoded pass --encoding srgb"
            )
    return EncodingReport(encoding, depth, False, notes)


# ---------------------------------------------------------------------------------------------
# reading


def read_raw_file(path: Path) -> np.ndarray:
    """A camera RAW file as linear float32 [H, W, 3] in units of the sensor's white level.

    LibRaw via rawpy: gamma 1, no auto-brightening, white balance 1 (no channel gains), the
    camera's native colour space (so the camera's own sensitivities), 16-bit output.
    """
    import rawpy

    try:
        with rawpy.imread(str(path)) as raw:
            rgb = raw.postprocess(
                gamma=(1, 1),
                no_auto_bright=True,
                output_bps=16,
                use_camera_wb=False,
                use_auto_wb=False,
                user_wb=[1.0, 1.0, 1.0, 1.0],
                output_color=rawpy.ColorSpace.raw,
            )
    except Exception as error:  # rawpy raises LibRawError subclasses and IOErrors
        raise ProcessError(f"{path}: not a readable camera RAW file ({error})") from None
    return np.asarray(rgb, np.float32) / np.float32(65535.0)


def read_encoded(path: Path) -> np.ndarray:
    """The stored values (before any decoding) as float32 [H, W, 3] in units of full scale."""
    if is_raw(path):
        return read_raw_file(path)
    try:
        return read_raw_image(path)[0]
    except ValueError as error:
        raise ProcessError(str(error)) from None


def read_capture(path: Path, encoding: str, saturation_level: float = 0.999) -> Tuple[np.ndarray, np.ndarray]:
    """Linear float32 [H, W, 3] and a boolean [H, W] mask of pixels not at the saturation level."""
    if is_raw(path):
        encoded = read_raw_file(path)
        return encoded, np.all(encoded < saturation_level, axis=-1)
    try:
        return read_linear_image(path, encoding, saturation_level)
    except ValueError as error:
        raise ProcessError(str(error)) from None


def decode(encoded: np.ndarray, encoding: str) -> np.ndarray:
    return srgb_to_linear(encoded) if encoding == "srgb" else encoded


# ---------------------------------------------------------------------------------------------
# linearity


@dataclass
class SuperpositionCheck:
    """How well the image under a sum of lights is a multiple of the sum of the single-light images."""

    error_linear: float
    """Relative RMS error if the files are linear."""
    error_srgb: float
    """The same if the files are sRGB-encoded (decoded before summing)."""
    scale_linear: float
    """Fitted factor total ≈ scale · Σ parts (linear hypothesis)."""
    num_pixels: int

    def summary(self) -> str:
        return (
            f"superposition error {self.error_linear:.2%} if linear (scale {self.scale_linear:.3f}), "
            f"{self.error_srgb:.2%} if sRGB, over {self.num_pixels} pixels"
        )


def superposition_check(
    parts: Sequence[np.ndarray],
    total: np.ndarray,
    saturation_level: float = 0.999,
    dark_level: float = 0.02,
) -> SuperpositionCheck:
    """Compare ``total`` with a scalar multiple of ``sum(parts)`` (all as stored, full scale 1).

    Pixels clipped in any image or darker than ``dark_level`` in ``total`` are left out. Under the
    wrong hypothesis no single scale fits, since a non-linear curve does not commute with sums.
    """
    stack = np.stack([np.asarray(p, np.float64) for p in parts] + [np.asarray(total, np.float64)])
    if len({s.shape for s in stack}) != 1:
        raise ProcessError("superposition check: images of different sizes")
    valid = np.all(stack < saturation_level, axis=(0, -1)) & (np.max(stack[-1], axis=-1) > dark_level)
    if valid.sum() < 100:
        raise ProcessError(
            f"superposition check: only {int(valid.sum())} pixels are neither clipped nor darker than {dark_level} "
            "of full scale; expose the reference images better"
        )

    def fit(values: np.ndarray) -> Tuple[float, float]:
        predicted = values[:-1].sum(axis=0)[valid]
        target = values[-1][valid]
        scale = float(np.sum(predicted * target) / max(np.sum(predicted * predicted), 1e-30))
        error = float(np.sqrt(np.mean((target - scale * predicted) ** 2)) / max(np.sqrt(np.mean(target**2)), 1e-30))
        return error, scale

    error_linear, scale_linear = fit(stack)
    error_srgb, _ = fit(srgb_to_linear(np.clip(stack, 0.0, None)))
    return SuperpositionCheck(error_linear, error_srgb, scale_linear, int(valid.sum()))


# ---------------------------------------------------------------------------------------------
# grey copies for structure from motion


def sfm_grey(linear: np.ndarray, valid: Optional[np.ndarray] = None, dark_channel_ratio: float = 0.05) -> np.ndarray:
    """A uint8 [H, W] grey copy for feature extraction, independent of the light's colour.

    Each channel is divided by its mean (grey world); channels whose mean is below
    ``dark_channel_ratio`` of the brightest are dropped (they hold noise, not texture, under a
    saturated light). The grey is given a 1/2.2 gamma and stretched between its 0.5 and 99.5
    percentiles.
    """
    linear = np.clip(np.asarray(linear, np.float64), 0.0, None)
    if valid is None or not valid.any():
        valid = np.ones(linear.shape[:2], bool)
    means = np.array([linear[..., c][valid].mean() for c in range(linear.shape[-1])])
    if not np.any(means > 0):
        return np.zeros(linear.shape[:2], np.uint8)
    keep = means >= dark_channel_ratio * means.max()
    weights = np.where(keep, 1.0 / np.maximum(means, 1e-30), 0.0) / keep.sum()
    grey = np.einsum("hwc,c->hw", linear, weights) ** (1.0 / 2.2)
    low, high = np.percentile(grey[valid], [0.5, 99.5])
    if high <= low:
        high = low + 1e-6
    return np.round(np.clip((grey - low) / (high - low), 0.0, 1.0) * 255.0).astype(np.uint8)
