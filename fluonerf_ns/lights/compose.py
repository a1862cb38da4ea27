"""Superposition: the image under a light is Σ_c a_c · I_c, with I_c the linear image under primary c.

The one home of composing and of unpacking the models' primary stack, for the models' loss and
metrics, the viewer's recomposition, ``fluonerf-render`` and the demo.
"""

from __future__ import annotations

import torch
from torch import Tensor


def compose(primary_images: Tensor, coeffs: Tensor) -> Tensor:
    """The image under a light: Σ_c coeffs[..., c] · primary_images[..., c, :].

    Always in float32 or wider, autocast (mixed precision) included: einsum would run in float16,
    which overflows above 65504 (bright lights, large coefficients) and rounds to 11 bits.
    """
    dtype = at_least_float32(primary_images)  # the images' precision decides, as before, but never below float32
    with torch.autocast(device_type=primary_images.device.type, enabled=False):
        return torch.einsum("...c,...cd->...d", coeffs.to(primary_images.device, dtype), primary_images.to(dtype))


def unpack_primary_stack(stack: Tensor, num_primaries: int) -> Tensor:
    """The primary images [..., C, 3] from the models' ``PRIMARY_STACK`` output [..., C*3]."""
    return stack.reshape(*stack.shape[:-1], num_primaries, 3)


def at_least_float32(*tensors: Tensor) -> torch.dtype:
    dtype = torch.float32
    for tensor in tensors:
        dtype = torch.promote_types(dtype, tensor.dtype)
    return dtype
