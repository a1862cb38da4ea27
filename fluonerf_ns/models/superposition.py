"""The superposition renderer: volume-render C×3 radiance channels, then compose with a light.

For any light with coefficients a, the image is Σ_c a_c · I_c, where I_c is the volume render
of the radiance under primary c with the ONE shared density. Compositing is linear, so this is
the same as rendering the mixed radiance; we render the C primaries because the viewer, the
metrics and relighting all want them, and it costs C×3 multiply-adds per sample.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from fluonerf_ns.lights.compose import at_least_float32

BackgroundColor = Literal["black", "last_sample"]


def render_primaries(primary_rgb: Tensor, weights: Tensor, background_color: BackgroundColor = "last_sample") -> Tensor:
    """Per-primary linear images [R, C, 3] from radiance [R, S, C, 3] and weights [R, S, 1].

    'last_sample' fills the transmittance left at the far end with the last sample's radiance,
    as nerfacto does; it is linear in the radiance, so superposition still holds.
    """
    dtype = at_least_float32(primary_rgb, weights)
    primary_rgb, weights = primary_rgb.to(dtype), weights.to(dtype)
    rendered = torch.sum(weights[..., None] * primary_rgb, dim=-3)
    if background_color == "last_sample":
        accumulation = torch.sum(weights, dim=-2)[..., None]  # [R, 1, 1]
        rendered = rendered + (1.0 - accumulation) * primary_rgb[..., -1, :, :]
    elif background_color != "black":
        raise ValueError(f"background must be 'black' or 'last_sample', got {background_color!r}")
    return rendered
