"""Pinhole cameras in nerfstudio's convention and their rays.

World: z up. Camera-to-world matrices follow nerfstudio / OpenGL: camera x right, y up, the
camera looks along its -z. Pixel (u, v) has its centre at (u + 0.5, v + 0.5) in OpenCV image
coordinates (v down), so the ray direction in camera space is
((u + 0.5 - cx) / fl_x, -(v + 0.5 - cy) / fl_y, -1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np


@dataclass
class PinholeCamera:
    """An undistorted pinhole camera (nerfstudio ``OPENCV`` model with zero distortion)."""

    camera_to_world: np.ndarray
    """[4, 4] camera-to-world, OpenGL convention."""
    fl_x: float
    fl_y: float
    cx: float
    cy: float
    width: int
    height: int

    def rays(self, samples_per_side: int = 1) -> Tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions, [H, W, s*s, 3] each (s = ``samples_per_side``).

        Sub-pixel samples sit on a regular s × s grid inside each pixel (a box filter), so a
        pixel is the exact average of its samples.
        """
        s = int(samples_per_side)
        offsets = (np.arange(s) + 0.5) / s
        u = np.arange(self.width)[None, :, None, None] + offsets[None, None, None, :]
        v = np.arange(self.height)[:, None, None, None] + offsets[None, None, :, None]
        u, v = np.broadcast_arrays(u, v)
        x = (u - self.cx) / self.fl_x
        y = -(v - self.cy) / self.fl_y
        directions = np.stack([x, y, -np.ones_like(x)], axis=-1).reshape(self.height, self.width, s * s, 3)
        rotation = self.camera_to_world[:3, :3]
        directions = directions @ rotation.T
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        origins = np.broadcast_to(self.camera_to_world[:3, 3], directions.shape).copy()
        return origins, directions

    @property
    def forward(self) -> np.ndarray:
        """Unit viewing direction in world space (the camera's -z)."""
        return -self.camera_to_world[:3, 2]

    def intrinsics_json(self) -> dict:
        return {
            "camera_model": "OPENCV",
            "fl_x": float(self.fl_x),
            "fl_y": float(self.fl_y),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "w": int(self.width),
            "h": int(self.height),
            "k1": 0.0,
            "k2": 0.0,
            "p1": 0.0,
            "p2": 0.0,
        }


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world [4, 4] of a camera at ``eye`` looking at ``target`` (OpenGL convention)."""
    eye = np.asarray(eye, float)
    forward = np.asarray(target, float) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-8:  # looking straight along up
        right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    matrix = np.eye(4)
    matrix[:3, 0] = right
    matrix[:3, 1] = true_up
    matrix[:3, 2] = -forward
    matrix[:3, 3] = eye
    return matrix


def make_camera(eye, target, resolution: int, fov_deg: float, aspect: float = 1.0) -> PinholeCamera:
    """A camera of ``resolution`` pixels wide (height = width / aspect) and horizontal field of view."""
    width = int(resolution)
    height = max(1, int(round(resolution / aspect)))
    focal = 0.5 * width / np.tan(np.radians(fov_deg) / 2.0)
    return PinholeCamera(look_at(eye, target), focal, focal, width / 2.0, height / 2.0, width, height)


def orbit_positions(
    rng: np.random.Generator,
    count: int,
    azimuth_range_deg: Tuple[float, float],
    elevation_range_deg: Tuple[float, float],
    radius_range: Tuple[float, float],
    stratified: bool = True,
) -> List[np.ndarray]:
    """Camera positions on a spherical shell; stratified in azimuth (jittered) or uniform random.

    Azimuth 0 is the -y direction (in front of the scene, where the display rig's display sits).
    """
    positions = []
    a0, a1 = np.radians(azimuth_range_deg)
    for i in range(count):
        if stratified:
            # equal-width azimuth strata over the arc, jittered inside each
            t = (i + 0.5 + rng.uniform(-0.35, 0.35)) / count
            azimuth = a0 + (a1 - a0) * t
        else:
            azimuth = rng.uniform(a0, a1)
        elevation = np.radians(rng.uniform(*elevation_range_deg))
        radius = rng.uniform(*radius_range)
        positions.append(
            radius * np.array([np.sin(azimuth) * np.cos(elevation), -np.cos(azimuth) * np.cos(elevation), np.sin(elevation)])
        )
    return positions
