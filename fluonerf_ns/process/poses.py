"""COLMAP poses to nerfstudio's transforms.json convention, similarity alignment and pose errors.

COLMAP gives world-to-camera in OpenCV axes (x right, y down, looking along +z). nerfstudio wants
camera-to-world in OpenGL axes (x right, y up, looking along -z), and its ``colmap_to_json`` also
re-orients the world (swap y and z, negate the new z) and records that as ``applied_transform``;
we do the same so that our data sets look like ``ns-process-data`` ones.
"""

from __future__ import annotations

from typing import Dict, Sequence, Tuple

import numpy as np

#: the world re-orientation nerfstudio's colmap_to_json applies (3 × 4)
APPLIED_TRANSFORM = np.eye(4)[:3, :][np.array([0, 2, 1]), :] * np.array([[1.0], [1.0], [-1.0]])


def colmap_to_nerfstudio(cam_from_world: np.ndarray) -> np.ndarray:
    """[4, 4] nerfstudio camera-to-world (OpenGL axes, re-oriented world) of a COLMAP [3, 4] world-to-camera."""
    w2c = np.eye(4)
    w2c[:3, :4] = np.asarray(cam_from_world, float)[:3, :4]
    c2w = np.linalg.inv(w2c)
    c2w[0:3, 1:3] *= -1
    c2w = c2w[np.array([0, 2, 1, 3]), :]
    c2w[2, :] *= -1
    return c2w


def nerfstudio_to_colmap(c2w: np.ndarray) -> np.ndarray:
    """Inverse of ``colmap_to_nerfstudio``: [3, 4] COLMAP world-to-camera."""
    c2w = np.array(c2w, float)
    c2w[2, :] *= -1
    c2w = c2w[np.array([0, 2, 1, 3]), :]
    c2w[0:3, 1:3] *= -1
    return np.linalg.inv(c2w)[:3, :4]


def colmap_world_to_nerfstudio(points: np.ndarray) -> np.ndarray:
    """COLMAP world points [n, 3] in the re-oriented world of the transforms.json."""
    points = np.asarray(points, float)
    return points @ APPLIED_TRANSFORM[:, :3].T + APPLIED_TRANSFORM[:, 3]


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = True) -> Tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising Σ |target - (s R source + t)|² (Umeyama 1991). Points are [n, 3]."""
    source = np.asarray(source, float)
    target = np.asarray(target, float)
    if source.shape != target.shape or source.ndim != 2 or source.shape[0] < 3:
        raise ValueError(f"umeyama needs two [n >= 3, d] arrays of the same shape, got {source.shape} and {target.shape}")
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    xs, xt = source - mu_s, target - mu_t
    covariance = xt.T @ xs / len(source)
    u, d, vt = np.linalg.svd(covariance)
    sign = np.eye(source.shape[1])
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[-1, -1] = -1
    rotation = u @ sign @ vt
    variance = np.mean(np.sum(xs**2, axis=1))
    scale = float(np.trace(np.diag(d) @ sign) / variance) if with_scale else 1.0
    translation = mu_t - scale * rotation @ mu_s
    return scale, rotation, translation


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """The angle of a rotation matrix, in degrees (accurate near 0, unlike arccos of the trace)."""
    from scipy.spatial.transform import Rotation

    u, _, vt = np.linalg.svd(np.asarray(rotation, float))  # nearest rotation, for slightly non-orthogonal input
    return float(np.degrees(Rotation.from_matrix(u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt).magnitude()))


def scene_size(camera_centres: np.ndarray) -> float:
    """The scene's size for relative position errors: the largest distance between two cameras."""
    centres = np.asarray(camera_centres, float)
    differences = centres[:, None, :] - centres[None, :, :]
    return float(np.sqrt(np.max(np.sum(differences**2, axis=-1))))


def pose_errors(estimated_c2w: Sequence[np.ndarray], true_c2w: Sequence[np.ndarray]) -> Dict[str, object]:
    """Camera rotation and position errors after the similarity that best maps estimated centres onto true ones.

    Both lists are [4, 4] camera-to-world matrices in the same camera axes (OpenGL here), in
    corresponding order. Position errors are also given relative to ``scene_size`` of the true cameras.
    """
    estimated = np.asarray(estimated_c2w, float)
    true = np.asarray(true_c2w, float)
    scale, rotation, translation = umeyama(estimated[:, :3, 3], true[:, :3, 3])
    aligned_centres = scale * estimated[:, :3, 3] @ rotation.T + translation
    position = np.linalg.norm(aligned_centres - true[:, :3, 3], axis=1)
    angles = np.array([rotation_angle_deg(t[:3, :3].T @ rotation @ e[:3, :3]) for e, t in zip(estimated, true)])
    size = scene_size(true[:, :3, 3])
    return {
        "num_cameras": int(len(true)),
        "scale": scale,
        "rotation_error_deg": {"mean": float(angles.mean()), "max": float(angles.max())},
        "position_error": {"mean": float(position.mean()), "max": float(position.max())},
        "scene_size": size,
        "position_error_relative": {"mean": float(position.mean() / size), "max": float(position.max() / size)},
        "per_camera_rotation_deg": angles.tolist(),
        "per_camera_position": position.tolist(),
    }


def canonical_rotation(camera_to_worlds: Sequence[np.ndarray]) -> np.ndarray:
    """A rotation of the world putting z along the cameras' mean up and x along their largest horizontal spread.

    SfM's world is oriented arbitrarily. nerfstudio re-orients only the up direction and then scales
    by the largest absolute camera coordinate, which depends on the rotation about that axis (by up
    to √2), so the same capture could land more or less of the scene in the contracted region.
    This fixes that rotation: x along the principal horizontal axis of the camera centres, its sign
    such that the cameras look along +y on average (as the generator's and most rigs' do).
    Cameras are [4, 4] camera-to-world, OpenGL axes.
    """
    c2w = np.asarray(camera_to_worlds, float)
    up = c2w[:, :3, 1].mean(axis=0)
    if np.linalg.norm(up) < 1e-9:
        return np.eye(3)
    z = up / np.linalg.norm(up)
    centres = c2w[:, :3, 3] - c2w[:, :3, 3].mean(axis=0)
    horizontal = centres - np.outer(centres @ z, z)
    if len(c2w) >= 2 and np.linalg.norm(horizontal) > 1e-12:
        _, _, vt = np.linalg.svd(horizontal, full_matrices=False)
        x = vt[0] - (vt[0] @ z) * z
    else:
        x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    forward = -c2w[:, :3, 2].mean(axis=0)
    if forward @ y < 0:
        x, y = -x, -y
    return np.stack([x, y, z])  # rows: new axes in old coordinates, so new = R @ old
