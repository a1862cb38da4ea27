"""Camera poses by structure from motion with pycolmap (SIFT on the CPU, matching, incremental mapping).

The images COLMAP sees are grey copies (``images.sfm_grey``) written under the work folder; the
caller maps their names back to the original colour images. All cameras share one intrinsic
calibration (``CameraMode.SINGLE``), OPENCV model (k1, k2, p1, p2) by default.

Import order matters: pycolmap imported before numpy, Pillow or zlib corrupts later zlib/PNG
writes (heap corruption or a hang at exit), so they are imported first here.
"""

from __future__ import annotations

import zlib  # noqa: F401  (before pycolmap, see the module docstring)

import numpy as np
import PIL.Image  # noqa: F401
import cv2  # noqa: F401

import shutil  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Dict, List, Literal, Optional, Sequence, Tuple  # noqa: E402

import pycolmap  # noqa: E402

from fluonerf_ns.process.errors import ProcessError  # noqa: E402

#: nerfstudio's names of each COLMAP camera model's parameters (transforms.json keys)
_NERFSTUDIO_PARAMS = {
    "SIMPLE_PINHOLE": ("PINHOLE", ["f", "cx", "cy"]),
    "PINHOLE": ("PINHOLE", ["fl_x", "fl_y", "cx", "cy"]),
    "SIMPLE_RADIAL": ("OPENCV", ["f", "cx", "cy", "k1"]),
    "RADIAL": ("OPENCV", ["f", "cx", "cy", "k1", "k2"]),
    "OPENCV": ("OPENCV", ["fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2"]),
    "FULL_OPENCV": ("OPENCV", ["fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"]),
    "OPENCV_FISHEYE": ("OPENCV_FISHEYE", ["fl_x", "fl_y", "cx", "cy", "k1", "k2", "k3", "k4"]),
}


@dataclass
class SfMOptions:
    """Structure-from-motion settings."""

    matcher: Literal["auto", "exhaustive", "sequential"] = "auto"
    """'auto': exhaustive up to 150 images, else sequential (images in capture order)."""
    sequential_overlap: int = 10
    """Sequential matching: match each image with this many following ones."""
    camera_model: Literal["OPENCV", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_PINHOLE"] = "OPENCV"
    """COLMAP camera model shared by all images (OPENCV: focal lengths, centre, k1, k2, p1, p2)."""
    focal_length_px: Optional[float] = None
    """Initial focal length in pixels (default: COLMAP's 1.2 × the larger image side); refined by bundle adjustment."""
    max_num_features: int = 8192
    """SIFT features per image."""
    peak_threshold: float = 0.0067
    """SIFT detection threshold (COLMAP's default 0.0067; lower finds more, weaker features)."""
    domain_size_pooling: bool = False
    """DSP-SIFT descriptors (more robust matching, slower extraction)."""
    relaxed: bool = False
    """Lower the inlier thresholds of two-view geometry and registration (strongly saturated textures)."""
    refine_distortion: Literal["final", "always", "never"] = "final"
    """When bundle adjustment refines the distortion: 'final' keeps it at 0 while images are registered and
    refines it in one last global adjustment (robust with few or small images: early distortion and focal
    length trade off and can derail registration); 'always': COLMAP's default; 'never': stays 0."""
    num_threads: int = -1
    """Threads for extraction, matching and mapping (-1: all)."""
    seed: int = 0
    """Random seed of the mapper (RANSAC), for repeatable runs."""


@dataclass
class SfMCamera:
    """The shared camera, as COLMAP estimated it."""

    model: str
    width: int
    height: int
    params: np.ndarray

    def opencv(self) -> Tuple[np.ndarray, np.ndarray]:
        """Intrinsic matrix K (COLMAP pixel convention: pixel centres at +0.5) and OpenCV distortion (k1, k2, p1, p2[, k3..k6])."""
        p = self.params
        if self.model == "SIMPLE_PINHOLE":
            f, cx, cy = p
            fx, fy, dist = f, f, np.zeros(4)
        elif self.model == "PINHOLE":
            fx, fy, cx, cy = p
            dist = np.zeros(4)
        elif self.model == "SIMPLE_RADIAL":
            f, cx, cy, k1 = p
            fx, fy, dist = f, f, np.array([k1, 0.0, 0.0, 0.0])
        elif self.model == "RADIAL":
            f, cx, cy, k1, k2 = p
            fx, fy, dist = f, f, np.array([k1, k2, 0.0, 0.0])
        elif self.model == "OPENCV":
            fx, fy, cx, cy = p[:4]
            dist = np.asarray(p[4:8], float)
        elif self.model == "FULL_OPENCV":
            fx, fy, cx, cy = p[:4]
            k1, k2, p1, p2, k3, k4, k5, k6 = p[4:12]
            dist = np.array([k1, k2, p1, p2, k3, k4, k5, k6])
        else:
            raise ProcessError(f"camera model {self.model} is not supported for patch transfer")
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), dist

    def intrinsics_json(self) -> dict:
        """The camera's transforms.json fields (nerfstudio's names)."""
        if self.model not in _NERFSTUDIO_PARAMS:
            raise ProcessError(f"camera model {self.model} has no nerfstudio equivalent")
        ns_model, names = _NERFSTUDIO_PARAMS[self.model]
        values = dict(zip(names, (float(v) for v in self.params)))
        if "f" in values:
            values["fl_x"] = values["fl_y"] = values.pop("f")
        out = {"camera_model": ns_model, "w": int(self.width), "h": int(self.height)}
        for key in ("fl_x", "fl_y", "cx", "cy", "k1", "k2", "k3", "k4", "p1", "p2"):
            if key in values:
                out[key] = values[key]
        if ns_model == "OPENCV":
            for key in ("k1", "k2", "p1", "p2"):
                out.setdefault(key, 0.0)
        return out


@dataclass
class SfMResult:
    """Poses and sparse structure of the largest reconstruction."""

    camera: Optional[SfMCamera]
    """None when nothing could be reconstructed."""
    cam_from_world: Dict[str, np.ndarray]
    """Grey-copy name -> [3, 4] world-to-camera (COLMAP world, OpenCV camera axes), registered images only."""
    observations: Dict[str, Tuple[np.ndarray, np.ndarray, np.ndarray]]
    """Name -> (xy [n, 2] COLMAP pixel coordinates, xyz [n, 3], 3D point ids) of the image's triangulated features."""
    points_xyz: np.ndarray
    """[P, 3] all 3D points."""
    num_input_images: int
    mean_reprojection_error_px: float
    num_models: int
    timings_s: Dict[str, float] = field(default_factory=dict)

    @property
    def num_registered(self) -> int:
        return len(self.cam_from_world)


def _extraction_options(options: SfMOptions) -> "pycolmap.FeatureExtractionOptions":
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.num_threads
    extraction.sift.max_num_features = options.max_num_features
    extraction.sift.peak_threshold = options.peak_threshold
    extraction.sift.domain_size_pooling = options.domain_size_pooling
    return extraction


def _reader_options(options: SfMOptions, width: int, height: int) -> "pycolmap.ImageReaderOptions":
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    if options.focal_length_px is not None:
        f, cx, cy = float(options.focal_length_px), width / 2.0, height / 2.0
        reader.camera_params = {
            "SIMPLE_PINHOLE": f"{f},{cx},{cy}",
            "PINHOLE": f"{f},{f},{cx},{cy}",
            "SIMPLE_RADIAL": f"{f},{cx},{cy},0",
            "RADIAL": f"{f},{cx},{cy},0,0",
            "OPENCV": f"{f},{f},{cx},{cy},0,0,0,0",
        }[options.camera_model]
    return reader


def run_sfm(image_dir: Path, names: Sequence[str], work_dir: Path, options: Optional[SfMOptions] = None) -> SfMResult:
    """Run extraction, matching and incremental mapping on the grey copies ``names`` in ``image_dir``.

    When nothing could be reconstructed the result registers no image (``camera`` None); the
    caller decides whether the number of registered images suffices.
    """
    options = options or SfMOptions()
    image_dir, work_dir = Path(image_dir), Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    database = work_dir / "database.db"
    sparse = work_dir / "sparse"
    if database.exists():
        database.unlink()
    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir(parents=True)
    names = list(names)
    if len(names) < 2:
        raise ProcessError(f"structure from motion needs at least 2 images, got {len(names)}")
    first = cv2.imread(str(image_dir / names[0]), cv2.IMREAD_GRAYSCALE)
    if first is None:
        raise ProcessError(f"{image_dir / names[0]}: grey copy not readable")
    height, width = first.shape[:2]
    timings: Dict[str, float] = {}

    started = time.perf_counter()
    pycolmap.extract_features(
        database,
        image_dir,
        image_names=names,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=_reader_options(options, width, height),
        extraction_options=_extraction_options(options),
        device=pycolmap.Device.cpu,
    )
    timings["extraction"] = time.perf_counter() - started

    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.num_threads
    verification = pycolmap.TwoViewGeometryOptions()
    if options.relaxed:
        verification.min_num_inliers = 10
    started = time.perf_counter()
    matcher = options.matcher
    if matcher == "auto":
        matcher = "exhaustive" if len(names) <= 150 else "sequential"
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(database, matching_options=matching, verification_options=verification, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = options.sequential_overlap
        pycolmap.match_sequential(
            database, matching_options=matching, pairing_options=pairing, verification_options=verification, device=pycolmap.Device.cpu
        )
    timings["matching"] = time.perf_counter() - started

    pipeline = pycolmap.IncrementalPipelineOptions()
    pipeline.num_threads = options.num_threads
    pipeline.random_seed = options.seed
    pipeline.mapper.random_seed = options.seed
    pipeline.min_model_size = 3
    if options.refine_distortion != "always":
        pipeline.ba_refine_extra_params = False
        pipeline.mapper.abs_pose_refine_extra_params = False
    if options.relaxed:
        pipeline.mapper.abs_pose_min_num_inliers = 15
        pipeline.mapper.init_min_num_inliers = 50
        pipeline.min_num_matches = 10
    started = time.perf_counter()
    reconstructions = pycolmap.incremental_mapping(database, image_dir, sparse, options=pipeline)
    timings["mapping"] = time.perf_counter() - started
    if not reconstructions:  # nothing reconstructed: the caller reports 0 registered images
        return SfMResult(None, {}, {}, np.zeros((0, 3)), len(names), float("nan"), 0, timings)
    best = max(reconstructions.values(), key=lambda r: r.num_reg_images())
    if options.refine_distortion == "final" and best.num_reg_images() >= 3:
        started = time.perf_counter()
        ba = pycolmap.BundleAdjustmentOptions()
        ba.refine_extra_params = True
        ba.refine_focal_length = True
        ba.print_summary = False
        pycolmap.bundle_adjustment(best, ba)
        timings["final_bundle_adjustment"] = time.perf_counter() - started
    cameras = list(best.cameras.values())
    camera = cameras[0]
    sfm_camera = SfMCamera(str(camera.model_name), int(camera.width), int(camera.height), np.asarray(camera.params, float))

    cam_from_world: Dict[str, np.ndarray] = {}
    observations: Dict[str, Tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for image in best.images.values():
        if not image.has_pose:
            continue
        cam_from_world[image.name] = np.asarray(image.cam_from_world().matrix(), float)
        xy, xyz, ids = [], [], []
        for point2d in image.points2D:
            if point2d.has_point3D():
                xy.append(np.asarray(point2d.xy, float))
                xyz.append(np.asarray(best.points3D[point2d.point3D_id].xyz, float))
                ids.append(int(point2d.point3D_id))
        observations[image.name] = (
            np.asarray(xy, float).reshape(-1, 2),
            np.asarray(xyz, float).reshape(-1, 3),
            np.asarray(ids, np.int64),
        )
    points = np.asarray([p.xyz for p in best.points3D.values()], float).reshape(-1, 3)
    return SfMResult(
        camera=sfm_camera,
        cam_from_world=cam_from_world,
        observations=observations,
        points_xyz=points,
        num_input_images=len(names),
        mean_reprojection_error_px=float(best.compute_mean_reprojection_error()),
        num_models=len(reconstructions),
        timings_s=timings,
    )


def registered_summary(result: SfMResult, names: Sequence[str]) -> List[str]:
    """The names (of ``names``) that were not registered."""
    return [n for n in names if n not in result.cam_from_world]
