"""Exact rendering of a view under any light spectrum.

Model: direct illumination of Lambertian (reflective and fluorescent) surfaces by the rig's
emitter samples, with shadow rays; no interreflection. For an emitter set E, a surface point x
with shading normal n receives

    g(x) = (1/π) Σ_e w_e · V(x, p_e) · max(0, n·ω_e) · cos_e / d_e²

(ω_e the unit direction to sample e at distance d_e, cos_e its emitting cosine or 1 when
isotropic; directional samples drop 1/d²). A pixel is the box-filtered average over s × s
sub-pixel samples, and with per-material blend weights w_m(x)

    pixel = Σ_m G_m · (T_m @ L),   G_m = mean over samples of g(x) w_m(x),

where T_m is material m's 3 × N transfer matrix. ``ViewRender`` stores G (per emitter set) and
T, so the image under any light is a small matrix product: exact, and linear in L by
construction. Rays are cast with trimesh's embree intersector (checked at start-up).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional

import numpy as np
import trimesh

from fluonerf_ns.synth.cameras import PinholeCamera
from fluonerf_ns.synth.rigs import EmitterSet
from fluonerf_ns.synth.scenes import Scene

SHADOW_EPSILON = 2e-4  # metres; offset of shadow-ray origins along the geometric normal


class EmbreeUnavailableError(RuntimeError):
    """trimesh would fall back to its slow pure-numpy ray tracer."""


class SceneRaycaster:
    """All scene objects merged into one mesh, traced with trimesh's embree intersector."""

    def __init__(self, scene: Scene):
        if not trimesh.ray.has_embree:
            raise EmbreeUnavailableError("trimesh cannot import embreex; install it (pip install embreex)")
        meshes = [o.mesh for o in scene.objects]
        self.mesh = trimesh.util.concatenate(meshes)
        self.face_object = np.concatenate([np.full(len(m.faces), i) for i, m in enumerate(meshes)])
        self.intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(self.mesh)
        self.vertex_normals = self.mesh.vertex_normals.copy()
        self.face_normals = self.mesh.face_normals.copy()
        self.smooth = np.array([o.smooth for o in scene.objects])
        # the embree scene, for distance-limited occlusion queries (tfar)
        self._embree = self.intersector._scene

    def first_hits(self, origins: np.ndarray, directions: np.ndarray):
        """(hit mask [n], triangle [n], location [n, 3]) of the first surface along each ray."""
        index_tri, index_ray, locations = self.intersector.intersects_id(
            origins, directions, multiple_hits=False, return_locations=True
        )
        n = len(origins)
        hit = np.zeros(n, bool)
        tri = np.full(n, -1, np.int64)
        loc = np.zeros((n, 3))
        hit[index_ray] = True
        tri[index_ray] = index_tri
        loc[index_ray] = locations
        return hit, tri, loc

    def occluded(self, origins: np.ndarray, directions: np.ndarray, distances: np.ndarray) -> np.ndarray:
        """Whether anything lies along each ray closer than ``distances`` (unit ``directions``)."""
        if len(origins) == 0:
            return np.zeros(0, bool)
        tfar = (np.asarray(distances, np.float64) * self._embree.scale).astype(np.float32)
        result = self._embree.run(origins, directions, dists=tfar, query="OCCLUDED")
        return np.asarray(result) != -1

    def shading_normals(self, tri: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Unit normals at ``points`` on triangles ``tri``: interpolated on smooth objects."""
        normals = self.face_normals[tri].copy()
        smooth = self.smooth[self.face_object[tri]]
        if np.any(smooth):
            faces = self.mesh.faces[tri[smooth]]
            bary = trimesh.triangles.points_to_barycentric(self.mesh.vertices[faces], points[smooth])
            interpolated = np.einsum("nk,nkd->nd", bary, self.vertex_normals[faces])
            normals[smooth] = interpolated / np.linalg.norm(interpolated, axis=1, keepdims=True)
        return normals


def geometric_factor(
    raycaster: SceneRaycaster,
    points: np.ndarray,
    shading_normals: np.ndarray,
    geometric_normals: np.ndarray,
    emitters: EmitterSet,
) -> np.ndarray:
    """g(x) for each point (see the module docstring); normals must face the viewer."""
    g = np.zeros(len(points))
    origins = points + SHADOW_EPSILON * geometric_normals
    for e in range(len(emitters.positions)):
        if emitters.directional:
            direction = emitters.positions[e] / np.linalg.norm(emitters.positions[e])
            cos_surface = shading_normals @ direction
            lit = (cos_surface > 0) & (geometric_normals @ direction > 0)
            index = np.flatnonzero(lit)
            if len(index) == 0:
                continue
            rays = np.ascontiguousarray(np.broadcast_to(direction, (len(index), 3)))
            visible = ~raycaster.occluded(origins[index], rays, np.full(len(index), 1e6))
            index = index[visible]
            g[index] += emitters.weights[e] * cos_surface[index]
            continue
        offset = emitters.positions[e] - points  # unnormalised ω · d
        cos_surface = np.einsum("nd,nd->n", shading_normals, offset)
        # light arriving from below the geometric surface is blocked by the surface itself
        lit = (cos_surface > 0) & (np.einsum("nd,nd->n", geometric_normals, offset) > 0)
        if emitters.normals is not None:
            cos_emitter = -(offset @ emitters.normals[e])
            lit &= cos_emitter > 0
        index = np.flatnonzero(lit)
        if len(index) == 0:
            continue
        to_light = emitters.positions[e] - origins[index]
        ray_length = np.sqrt(np.einsum("nd,nd->n", to_light, to_light))
        visible = ~raycaster.occluded(origins[index], to_light / ray_length[:, None], ray_length - SHADOW_EPSILON)
        index = index[visible]
        d2 = np.einsum("nd,nd->n", offset[index], offset[index])
        # cosines are dot products with the unnormalised offset, hence the extra 1/d per cosine
        contribution = cos_surface[index] / np.sqrt(d2) / d2
        if emitters.normals is not None:
            contribution *= cos_emitter[index] / np.sqrt(d2)
        g[index] += emitters.weights[e] * contribution
    return g / np.pi


@dataclass
class ViewRender:
    """Everything needed to form a view's exact image under any light (see the module docstring)."""

    camera: PinholeCamera
    coverage: Dict[str, np.ndarray]
    """Emitter set name -> G, [M, H, W]: per-material box-filtered geometric factor."""
    transfer: np.ndarray
    """[M, 3, N] transfer matrices of the scene's materials."""
    reflective_transfer: np.ndarray
    """[M, 3, N] the same with fluorescence switched off (for comparisons)."""
    depth: np.ndarray
    """[H, W] z-depth (along the optical axis) of the pixel-centre ray; inf where it hits nothing."""
    fluorescent_fraction: np.ndarray
    """[H, W] fraction of the pixel's area covered by fluorescent materials."""
    material_fraction: np.ndarray = field(repr=False, default=None)
    """[M, H, W] area fraction of each material in each pixel."""

    def image(self, spectrum: np.ndarray, emitters: str = "rig", fluorescence: bool = True) -> np.ndarray:
        """Linear camera RGB [H, W, 3] under ``spectrum`` ([N]) from emitter set ``emitters``."""
        return self.images(np.asarray(spectrum, float)[None], emitters, fluorescence)[0]

    def images(self, spectra: np.ndarray, emitters: str = "rig", fluorescence: bool = True) -> np.ndarray:
        """Linear camera RGB [K, H, W, 3] under each of ``spectra`` ([K, N])."""
        if emitters not in self.coverage:
            raise KeyError(f"no emitter set {emitters!r} was rendered; have {', '.join(self.coverage)}")
        transfer = self.transfer if fluorescence else self.reflective_transfer
        responses = np.einsum("mcn,kn->kmc", transfer, np.atleast_2d(np.asarray(spectra, float)))
        return np.einsum("mhw,kmc->khwc", self.coverage[emitters], responses)

    def edge_mask(self, radius: int = 1, threshold: float = 0.05) -> np.ndarray:
        """Pixels within ``radius`` of a depth discontinuity or sharp crease, or next to a pixel that hits nothing.

        Inverse depth is affine in pixel coordinates on a plane, so its second difference is zero
        on planes, small on smooth curved surfaces and large across an occlusion boundary: a
        pixel is an edge where |Δ²(1/z)| exceeds ``threshold`` · 1/z along a row, column or diagonal.
        """
        finite = np.isfinite(self.depth)
        inverse = np.where(finite, 1.0 / np.where(finite, self.depth, 1.0), 0.0)
        height, width = inverse.shape
        padded = np.pad(inverse, 1, mode="edge")
        padded_finite = np.pad(finite, 1, mode="edge")
        centre = padded[1:-1, 1:-1]
        edge = np.zeros((height, width), bool)
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            before = padded[1 - dy : 1 - dy + height, 1 - dx : 1 - dx + width]
            after = padded[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]
            second = np.abs(before - 2.0 * centre + after)
            edge |= second > threshold * np.maximum(centre, 1e-12)
            edge |= padded_finite[1 - dy : 1 - dy + height, 1 - dx : 1 - dx + width] != finite
            edge |= padded_finite[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width] != finite
        for _ in range(max(radius, 0)):
            grown = edge.copy()
            grown[1:] |= edge[:-1]
            grown[:-1] |= edge[1:]
            grown[:, 1:] |= edge[:, :-1]
            grown[:, :-1] |= edge[:, 1:]
            edge = grown
        return edge


def render_view(
    scene: Scene,
    camera: PinholeCamera,
    emitter_sets: Dict[str, EmitterSet],
    sensitivities: np.ndarray,
    samples_per_side: int = 2,
    raycaster: Optional[SceneRaycaster] = None,
    transfer: Optional[np.ndarray] = None,
) -> ViewRender:
    """Trace one view: primary rays, material weights and g for every emitter set.

    Pass ``raycaster`` and ``transfer`` (``scene_transfer``) to reuse them across views.
    """
    raycaster = raycaster or SceneRaycaster(scene)
    if transfer is None:
        transfer, reflective = scene_transfer(scene, sensitivities)
    else:
        transfer, reflective = transfer
    num_materials = len(scene.materials)
    h, w, s2 = camera.height, camera.width, samples_per_side**2
    origins, directions = camera.rays(samples_per_side)
    origins = origins.reshape(-1, 3)
    directions = directions.reshape(-1, 3)
    hit, tri, points = raycaster.first_hits(origins, directions)

    index = np.flatnonzero(hit)
    tri_hit = tri[index]
    p = points[index]
    d = directions[index]
    geometric = raycaster.face_normals[tri_hit].copy()
    shading = raycaster.shading_normals(tri_hit, p)
    # face the viewer (thin sheets are seen from both sides)
    flip = np.einsum("nd,nd->n", geometric, d) > 0
    geometric[flip] *= -1
    shading[flip] *= -1
    # an interpolated normal facing away from the viewer would shade a visible point as unlit
    back = np.einsum("nd,nd->n", shading, d) > 0
    shading[back] = geometric[back]

    weights = np.zeros((len(index), num_materials))
    objects = raycaster.face_object[tri_hit]
    for object_index in np.unique(objects):
        rows = objects == object_index
        weights[rows] = scene.objects[object_index].material_weights(p[rows], shading[rows], num_materials)

    coverage = {}
    for name, emitters in emitter_sets.items():
        g = geometric_factor(raycaster, p, shading, geometric, emitters)
        per_sample = np.zeros((len(origins), num_materials))
        per_sample[index] = weights * g[:, None]
        coverage[name] = per_sample.reshape(h, w, s2, num_materials).mean(axis=2).transpose(2, 0, 1)

    fractions = np.zeros((len(origins), num_materials))
    fractions[index] = weights
    material_fraction = fractions.reshape(h, w, s2, num_materials).mean(axis=2).transpose(2, 0, 1)
    fluorescent = np.array([m.is_fluorescent for m in scene.materials])
    fluorescent_fraction = material_fraction[fluorescent].sum(axis=0) if fluorescent.any() else np.zeros((h, w))

    # depth of the pixel-centre ray
    centre_origins, centre_directions = camera.rays(1)
    c_hit, _, c_points = raycaster.first_hits(centre_origins.reshape(-1, 3), centre_directions.reshape(-1, 3))
    z = (c_points - camera.camera_to_world[:3, 3]) @ camera.forward
    depth = np.where(c_hit, z, np.inf).reshape(h, w)
    return ViewRender(
        camera=camera,
        coverage=coverage,
        transfer=transfer,
        reflective_transfer=reflective,
        depth=depth,
        fluorescent_fraction=fluorescent_fraction,
        material_fraction=material_fraction,
    )


def scene_transfer(scene: Scene, sensitivities: np.ndarray):
    """([M, 3, N] transfer matrices, [M, 3, N] with fluorescence off) of the scene's materials."""
    full = np.stack([m.transfer_matrix(sensitivities) for m in scene.materials])
    reflective = np.stack([m.reflective_part().transfer_matrix(sensitivities) for m in scene.materials])
    return full, reflective
