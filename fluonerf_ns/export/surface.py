"""Surface points of a trained FluoNeRF model, with every primary's linear colour, from one field evaluation.

The rays are the training cameras' pixels (every ``pixel_stride``-th along rows and columns, camera
by camera, row by row); each ray's point is at the model's depth, kept where the accumulation
exceeds ``min_accumulation``. The rays carry no light, so depth and opacity are those the viewer
shows (models whose geometry depends on the light, RGB-NeRF, use the viewing light).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from fluonerf_ns.lights.compose import unpack_primary_stack
from fluonerf_ns.lights.names import COEFFS_KEY, PRIMARY_STACK


@dataclass
class SurfaceSamples:
    """Points on the model's surface."""

    positions: np.ndarray
    """[P, 3] in the model's (nerfstudio's scaled) frame."""
    primary_linear: np.ndarray
    """[P, C, 3] linear camera RGB under each primary alone."""
    directions: np.ndarray
    """[P, 3] unit direction of the ray that found each point (from the camera to the point)."""


def camera_rays(cameras, index: int, pixel_stride: int):
    """The ray bundle [H/stride, W/stride] of one camera at 1/stride resolution, without the frame's light."""
    camera = cameras[index : index + 1]
    if pixel_stride != 1:
        camera.rescale_output_resolution(1.0 / pixel_stride)
    bundle = camera.generate_rays(camera_indices=0, keep_shape=True)
    bundle.metadata = {key: value for key, value in (bundle.metadata or {}).items() if key != COEFFS_KEY}
    return bundle


@torch.no_grad()
def sample_surface(
    model,
    cameras,
    pixel_stride: int = 1,
    max_points: Optional[int] = None,
    min_accumulation: float = 0.5,
) -> SurfaceSamples:
    """Surface points seen by ``cameras`` (see the module doc); at most ``max_points``, evenly spaced in that order."""
    positions, primaries, directions = [], [], []
    for index in range(len(cameras)):
        bundle = camera_rays(cameras, index, pixel_stride).to(model.device)
        with model.primary_stack():
            outputs = model.get_outputs_for_camera_ray_bundle(bundle)
        keep = (outputs["accumulation"][..., 0] > min_accumulation).reshape(-1)
        points = bundle.origins + bundle.directions * outputs["depth"]
        stack = unpack_primary_stack(outputs[PRIMARY_STACK], model.num_primaries)
        positions.append(points.reshape(-1, 3)[keep].double().cpu().numpy())
        primaries.append(stack.reshape(-1, model.num_primaries, 3)[keep].float().cpu().numpy())
        directions.append(bundle.directions.reshape(-1, 3)[keep].double().cpu().numpy())
    samples = SurfaceSamples(np.concatenate(positions), np.concatenate(primaries), np.concatenate(directions))
    if max_points is not None and len(samples.positions) > max_points:
        chosen = np.unique(np.linspace(0, len(samples.positions) - 1, max_points).round().astype(np.int64))
        samples = SurfaceSamples(samples.positions[chosen], samples.primary_linear[chosen], samples.directions[chosen])
    return samples
