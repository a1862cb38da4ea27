"""Image reading for linear data: 16-bit PNG/TIFF, EXR, and 8-bit sRGB decoded to linear.

nerfstudio reads images through Pillow, which cannot hold 16-bit RGB; we read through OpenCV.
Superposition only holds in linear camera values, so sRGB inputs are decoded here, before any
loss, and clipped pixels are reported so that they can be masked out.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Literal, NamedTuple, Tuple

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from fluonerf_ns.spectra.srgb import srgb_to_linear  # noqa: E402

ImageEncoding = Literal["linear", "srgb"]


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_TAIL_BYTES = 1024  # where a PNG's IEND / a JPEG's end-of-image marker must be (writers may pad a little)


class ImageHeader(NamedTuple):
    width: int
    height: int
    bit_depth: int
    """Bits per channel; 32 for float."""


def _jpeg_size(data: bytes, path: Path) -> Tuple[int, int]:
    """(width, height) from a JPEG's start-of-frame segment."""
    offset = 2
    while offset + 4 <= len(data):
        if data[offset] != 0xFF:
            raise ValueError(f"{path}: corrupt JPEG (bad marker at byte {offset})")
        marker = data[offset + 1]
        if marker == 0xFF:  # fill byte
            offset += 1
            continue
        length = struct.unpack(">H", data[offset + 2 : offset + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if offset + 9 > len(data):
                break
            height, width = struct.unpack(">HH", data[offset + 5 : offset + 9])
            return width, height
        offset += 2 + length
    raise ValueError(f"{path}: truncated JPEG (no frame header in {len(data)} bytes)")


def image_header(path: Path) -> ImageHeader:
    """Size and bit depth of an image file, checked cheaply for truncation before any training.

    PNG and JPEG: reads the header and the file's last kilobyte (a truncated file has no end
    marker); other formats (TIFF, EXR) are decoded. Raises ``ValueError`` naming the file.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(65536)
        handle.seek(max(0, size - _TAIL_BYTES))
        tail = handle.read()
    if head[:8] == PNG_SIGNATURE:
        if len(head) < 33 or head[12:16] != b"IHDR":
            raise ValueError(f"{path}: PNG file too short to hold its header ({size} bytes)")
        width, height, depth = struct.unpack(">IIB", head[16:25])
        if b"IEND" not in tail:
            raise ValueError(f"{path}: truncated PNG ({size} bytes, no end chunk): the file was cut short")
        return ImageHeader(int(width), int(height), int(depth))
    if head[:2] == b"\xff\xd8":
        try:
            width, height = _jpeg_size(head, path)
        except ValueError:
            if len(head) >= size:
                raise
            width, height = _jpeg_size(path.read_bytes(), path)  # metadata longer than what we read first
        if b"\xff\xd9" not in tail:
            raise ValueError(f"{path}: truncated JPEG ({size} bytes, no end-of-image marker): the file was cut short")
        return ImageHeader(width, height, 8)
    if size < 8:
        raise ValueError(f"{path}: file too short to be an image ({size} bytes)")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    depth = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}.get(image.dtype, 32)
    return ImageHeader(int(image.shape[1]), int(image.shape[0]), depth)


def image_bit_depth(path: Path) -> int:
    """Bits per channel of an image file (reads only the header when it can); 32 for float."""
    return image_header(path).bit_depth


def default_encoding(bit_depth: int) -> ImageEncoding:
    """8-bit files are sRGB-encoded; 16-bit and float files are linear."""
    return "srgb" if bit_depth <= 8 else "linear"


def read_raw_image(path: Path) -> Tuple[np.ndarray, float]:
    """An image as float32 [H, W, 3] RGB in units of full scale, and that full scale's value (1 for float)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    if image.ndim == 2:
        image = image[:, :, None].repeat(3, axis=2)
    if image.shape[2] == 4:
        image = image[:, :, :3]  # alpha is not light: ignore it
    image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.dtype == np.uint8:
        full_scale = 255.0
    elif image.dtype == np.uint16:
        full_scale = 65535.0
    else:
        full_scale = 1.0
    return image.astype(np.float32) / np.float32(full_scale), full_scale


def read_linear_image(
    path: Path, encoding: ImageEncoding, saturation_level: float = 0.999, scale_factor: float = 1.0
) -> Tuple[np.ndarray, np.ndarray]:
    """Linear float32 [H, W, 3] image and a boolean [H, W] mask of pixels that are not clipped."""
    raw, full_scale = read_raw_image(path)
    if scale_factor != 1.0:
        height, width = raw.shape[:2]
        size = (int(width * scale_factor), int(height * scale_factor))
        raw = cv2.resize(raw, size, interpolation=cv2.INTER_AREA)
    valid = np.all(raw < saturation_level, axis=-1) if full_scale != 1.0 else np.all(np.isfinite(raw), axis=-1)
    linear = srgb_to_linear(raw) if encoding == "srgb" else raw
    return np.ascontiguousarray(linear, dtype=np.float32), valid


def write_linear_png16(path: Path, linear: np.ndarray) -> None:
    """Write a linear [H, W, 3] image in [0, 1] as a 16-bit PNG (OpenCV; values above 1 clip)."""
    quantised = np.round(np.clip(linear, 0.0, 1.0) * 65535.0).astype(np.uint16)
    if not cv2.imwrite(str(path), cv2.cvtColor(quantised, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write image")
