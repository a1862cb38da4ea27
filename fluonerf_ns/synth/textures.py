"""Procedural 3D textures: scalar fields over object-space points, values in [0, 1].

Textures are solid (evaluated at 3D points in the object's own frame), so they stick to the
object whatever the view, have detail at every scale down to ``finest_scale`` and need no UV
maps. Material maps blend materials with these fields (see ``scenes.py``).
"""

from __future__ import annotations

import numpy as np


def smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    """0 below edge0, 1 above edge1, a C¹ ramp between (soft edges antialias fine detail)."""
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class ValueNoise:
    """Seeded 3D value noise (trilinear with smoothstep weights) on an integer lattice."""

    def __init__(self, seed: int, table_size: int = 256):
        rng = np.random.default_rng(seed)
        self._perm = np.concatenate([rng.permutation(table_size)] * 2)
        self._values = rng.random(table_size)
        self._size = table_size

    def _lattice(self, ix: np.ndarray, iy: np.ndarray, iz: np.ndarray) -> np.ndarray:
        p = self._perm
        m = self._size
        return self._values[p[(p[(p[ix % m] + iy) % m] + iz) % m]]

    def __call__(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, np.float64)
        base = np.floor(points)
        frac = points - base
        i = base.astype(np.int64)
        w = frac * frac * (3.0 - 2.0 * frac)
        out = np.zeros(len(points))
        for dx in (0, 1):
            wx = w[:, 0] if dx else 1.0 - w[:, 0]
            for dy in (0, 1):
                wy = w[:, 1] if dy else 1.0 - w[:, 1]
                for dz in (0, 1):
                    wz = w[:, 2] if dz else 1.0 - w[:, 2]
                    out += wx * wy * wz * self._lattice(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz)
        return out


def fbm(points: np.ndarray, scale: float, seed: int, octaves: int = 5, gain: float = 0.5) -> np.ndarray:
    """Fractal sum of value noise, features of size ``scale`` down to scale / 2^(octaves-1); in [0, 1]."""
    noise = ValueNoise(seed)
    points = np.asarray(points, np.float64) / scale
    total = np.zeros(len(points))
    amplitude, norm = 1.0, 0.0
    for octave in range(octaves):
        # offset each octave so lattice artefacts do not line up
        total += amplitude * noise(points * (2.0**octave) + 17.31 * octave)
        norm += amplitude
        amplitude *= gain
    return total / norm


def spots(points: np.ndarray, scale: float, seed: int, coverage: float = 0.35, softness: float = 0.04) -> np.ndarray:
    """Irregular blotches covering roughly ``coverage`` of the surface.

    The threshold is a fixed function of ``coverage`` (fbm values are roughly normal around 0.47
    with a spread of ~0.12), never a statistic of the points asked for, so every view agrees.
    """
    field = fbm(points, scale, seed, octaves=4)
    threshold = 0.47 + 0.3 * (0.5 - coverage)
    return smoothstep(threshold - softness, threshold + softness, field)


def stripes(points: np.ndarray, direction, period: float, duty: float = 0.5, softness: float = 0.08, wobble: float = 0.0, seed: int = 0) -> np.ndarray:
    """Parallel bands across ``direction`` (1 inside a band), optionally wobbled by noise."""
    direction = np.asarray(direction, float)
    direction = direction / np.linalg.norm(direction)
    phase = points @ direction / period
    if wobble:
        phase = phase + wobble * (fbm(points, period * 2.0, seed, octaves=3) - 0.5)
    frac = phase - np.floor(phase)
    # distance to the band edges in units of the period
    inside = np.minimum(frac, duty - frac)
    return smoothstep(-softness * 0.5, softness * 0.5, np.where(frac < duty, inside, -np.minimum(frac - duty, 1.0 - frac)))


def checker(points: np.ndarray, size: float, softness: float = 0.06) -> np.ndarray:
    """3D checkerboard of cells ``size`` wide, with soft cell borders."""
    s = np.sin(np.pi * points / size)
    product = s[:, 0] * s[:, 1] * s[:, 2]
    return smoothstep(-softness, softness, product)


def wood_rings(points: np.ndarray, axis, ring_spacing: float, seed: int, distortion: float = 0.6) -> np.ndarray:
    """Growth rings around ``axis`` through the origin, distorted by noise, with fine grain."""
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    radial = points - np.outer(points @ axis, axis)
    radius = np.linalg.norm(radial, axis=1)
    warped = radius / ring_spacing + distortion * fbm(points * np.array([1.0, 1.0, 0.25]), ring_spacing * 3, seed, octaves=4)
    rings = 0.5 + 0.5 * np.cos(2.0 * np.pi * warped)
    grain = fbm(points, ring_spacing * 0.15, seed + 1, octaves=2)
    return np.clip(0.75 * rings**3 + 0.25 * grain, 0.0, 1.0)


def tiles(points2d: np.ndarray, size: float, grout: float = 0.04, softness: float = 0.01) -> np.ndarray:
    """Grout lines of square tiles in a plane (1 on the grout); ``points2d`` [n, 2]."""
    frac = points2d / size - np.floor(points2d / size)
    distance = np.min(np.minimum(frac, 1.0 - frac), axis=1) * size
    return 1.0 - smoothstep(grout / 2 - softness, grout / 2 + softness, distance)
