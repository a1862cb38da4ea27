"""The sRGB transfer curve (IEC 61966-2-1), for numpy arrays and torch tensors alike.

Superposition holds in linear camera values only; this is the one place that encodes for display
(8-bit metrics, PNGs, the viewer) and decodes 8-bit sRGB inputs.
"""

from __future__ import annotations

from typing import Union

import numpy as np
import torch

ArrayLike = Union[np.ndarray, torch.Tensor]


def srgb_to_linear(encoded: ArrayLike) -> ArrayLike:
    """IEC 61966-2-1 sRGB decoding (numpy or torch)."""
    lib = torch if isinstance(encoded, torch.Tensor) else np
    return lib.where(encoded <= 0.04045, encoded / 12.92, ((lib.clip(encoded, 0.04045, None) + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(linear: ArrayLike, clip: bool = True) -> ArrayLike:
    """IEC 61966-2-1 sRGB encoding of values clipped to [0, 1] (numpy or torch).

    ``clip=False`` keeps values above 1 (and the linear segment below 0) unclipped, so a loss on
    the encoded values keeps a gradient there.
    """
    lib = torch if isinstance(linear, torch.Tensor) else np
    if clip:
        linear = lib.clip(linear, 0.0, 1.0)
    return lib.where(linear <= 0.0031308, 12.92 * linear, 1.055 * lib.clip(linear, 0.0031308, None) ** (1 / 2.4) - 0.055)
