"""An upright spiral around a camera: nerfstudio's ``get_spiral_path`` with the world's up taken right.

nerfstudio builds each spiral pose in the start camera's frame and takes as that frame's up vector
``c2w[:3, 2]`` (the camera's backward axis, in world coordinates; its comment says "scene is z up").
The world's +z in the camera's frame is ``c2w[:3, :3]^T z = c2w[2, :3]``, the third row: with the
column the spiral's roll follows the start camera's heading, so a scene seen from the front comes out
upside down and one seen from the side lies on its side. Everything else is nerfstudio's path.
"""

from __future__ import annotations

import torch

from nerfstudio.cameras import camera_utils
from nerfstudio.cameras.camera_paths import get_spiral_path
from nerfstudio.cameras.cameras import Cameras
from nerfstudio.utils import poses as pose_utils


def upright_spiral_path(camera: Cameras, steps: int = 30, radius: float = 1.0, rots: int = 2, zrate: float = 0.5) -> Cameras:
    """Spiral poses around ``camera`` whose up vectors follow the world's +z (nerfstudio's z-up scenes)."""
    path = get_spiral_path(camera, steps=steps, radius=radius, rots=rots, zrate=zrate)  # intrinsics, times, types
    c2w = camera.camera_to_worlds[0]
    up = c2w[2, :3]  # world +z in the camera's frame
    focal = torch.min(camera.fx[0], camera.fy[0])
    target = torch.tensor([0.0, 0.0, -float(focal)], device=camera.device)
    rad = torch.tensor([radius] * 3, device=camera.device)
    global_c2w = pose_utils.to4x4(c2w)
    poses = []
    for theta in torch.linspace(0.0, 2.0 * torch.pi * rots, steps + 1)[:-1]:
        center = torch.tensor([torch.cos(theta), -torch.sin(theta), -torch.sin(theta * zrate)], device=camera.device) * rad
        local = pose_utils.to4x4(camera_utils.viewmatrix(center - target, up, center))
        poses.append(torch.matmul(global_c2w, local)[:3, :4])
    path.camera_to_worlds = torch.stack(poses, dim=0)
    return path
