"""Photo-like captures rendered by the spectral generator, with their ground truth (tests, experiments).

A display capture: frames from the generator's orbit cameras, each under its own mixture of the
display's primaries (the coefficients are the ground truth), reference images under each primary
(and white) from one fixed viewpoint, and a patch box on the reflective floor of that view.
A light-stage capture: frames under random subsets of LEDs at random intensities (a sync CSV),
spectrometer-like CSVs of the LEDs and of target lights (irregular, fine wavelength sampling), and
the true poses as a nerfstudio transforms.json (for ``--poses``).

    python -m tests.helpers.synthetic_capture display --out /tmp/capture --num-views 12
    python -m tests.helpers.synthetic_capture references --data data/fluonerf-synth/cube-and-ball-display --out /tmp/refs
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import named_light
from fluonerf_ns.synth.cameras import PinholeCamera, make_camera
from fluonerf_ns.synth.config import SynthConfig
from fluonerf_ns.synth.generate import SynthSetup
from fluonerf_ns.synth.render import ViewRender

#: world point on the display rig's floor, in front of the objects, where the patch goes
FLOOR_PATCH_POINT = np.array([0.05, -0.35, 0.0])


def reference_camera(setup: SynthSetup, resolution: int, azimuth_deg: float = 8.0, elevation_deg: float = 32.0, radius: float = 2.0) -> PinholeCamera:
    """The fixed viewpoint of the reference images (azimuth 0 faces the display side)."""
    azimuth, elevation = np.radians(azimuth_deg), np.radians(elevation_deg)
    eye = radius * np.array([np.sin(azimuth) * np.cos(elevation), -np.cos(azimuth) * np.cos(elevation), np.sin(elevation)])
    return make_camera(eye + setup.scene.target, setup.scene.target, resolution, setup.config.fov_deg)


def _world_points(view: ViewRender) -> np.ndarray:
    camera = view.camera
    origins, directions = camera.rays(1)
    directions = directions[:, :, 0]
    along = directions @ camera.forward
    depth = np.where(np.isfinite(view.depth), view.depth, 0.0)
    return origins[:, :, 0] + directions * (depth / along)[..., None]


def floor_patch_box(view: ViewRender, size: int, point: np.ndarray = FLOOR_PATCH_POINT) -> Tuple[int, int, int, int]:
    """A size × size box (x0, y0, x1, y1) of lit, non-fluorescent floor near ``point`` in a rendered view."""
    world = _world_points(view)
    floor = np.isfinite(view.depth) & (np.abs(world[..., 2]) < 1e-3)
    return _box_on(view, floor, size, point, "lit reflective floor")


def sphere_patch_box(view: ViewRender, centre: Sequence[float], radius: float, size: int) -> Tuple[int, int, int, int]:
    """A size × size box of lit, non-fluorescent surface of a sphere (e.g. woodwork's knob): a curved patch."""
    world = _world_points(view)
    distance = np.linalg.norm(world - np.asarray(centre, float), axis=-1)
    on_sphere = np.isfinite(view.depth) & (np.abs(distance - radius) < 0.02 * radius)
    return _box_on(view, on_sphere, size, np.asarray(centre, float), "lit reflective sphere")


#: cube-and-ball's ball (centre, radius; fluonerf_ns/synth/scenes.py)
CUBE_AND_BALL_BALL = (np.array([0.3, -0.08, 0.2]), 0.2)


def _box_on(view: ViewRender, surface: np.ndarray, size: int, point: np.ndarray, what: str) -> Tuple[int, int, int, int]:
    """The size × size box fully on lit, non-fluorescent pixels of ``surface`` whose centre is nearest ``point``'s image."""
    camera = view.camera
    surface = surface & (view.fluorescent_fraction == 0) & ~view.edge_mask(radius=1)
    coverage = view.coverage["rig"].sum(axis=0)
    if surface.any():
        surface &= coverage > 0.5 * np.median(coverage[surface])
    # candidate boxes fully on the surface, by an integral image
    integral = np.pad(surface.astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    full = integral[size:, size:] - integral[:-size, size:] - integral[size:, :-size] + integral[:-size, :-size]
    ok = full == size * size  # [h - size + 1, w - size + 1], indexed by the box's top-left corner
    if not ok.any():
        raise RuntimeError(f"no {size}×{size} box of {what} in the reference view")
    w2c = np.linalg.inv(camera.camera_to_world)
    p = w2c[:3, :3] @ point + w2c[:3, 3]
    u = camera.fl_x * p[0] / -p[2] + camera.cx - 0.5
    v = -camera.fl_y * p[1] / -p[2] + camera.cy - 0.5
    ys, xs = np.nonzero(ok)
    best = int(np.argmin((xs + size / 2 - u) ** 2 + (ys + size / 2 - v) ** 2))
    x0, y0 = int(xs[best]), int(ys[best])
    return x0, y0, x0 + size, y0 + size


def _write_png16(path: Path, linear: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = np.round(np.clip(linear, 0.0, 1.0) * 65535.0).astype(np.uint16)
    if not cv2.imwrite(str(path), np.ascontiguousarray(data[..., ::-1])):
        raise OSError(f"{path}: could not write")


def _write_srgb8(path: Path, linear: np.ndarray) -> None:
    from fluonerf_ns.spectra.srgb import linear_to_srgb

    path.parent.mkdir(parents=True, exist_ok=True)
    data = np.round(linear_to_srgb(np.clip(linear, 0.0, 1.0)) * 255.0).astype(np.uint8)
    if not cv2.imwrite(str(path), np.ascontiguousarray(data[..., ::-1])):
        raise OSError(f"{path}: could not write")


def spectrometer_csv(path: Path, names: Sequence[str], spectra: np.ndarray, start_nm: float = 290.0, end_nm: float = 780.0, step_nm: float = 0.37, noise: float = 0.0, seed: int = 0) -> None:
    """Write spectra (on the grid) as a spectrometer would: fine irregular sampling, optional noise, a preamble."""
    rng = np.random.default_rng(seed)
    base = np.arange(start_nm, end_nm, step_nm)
    wavelengths = base + rng.uniform(-0.3, 0.3, size=len(base)) * step_nm
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        handle.write("# synthetic spectrometer export\n# integration time 100 ms\n")
        writer = csv.writer(handle)
        writer.writerow(["Wavelength (nm)", *names])
        columns = [np.interp(wavelengths, WAVELENGTHS_NM, s, left=0.0, right=float(s[-1])) for s in spectra]
        peak = max(float(np.max(s)) for s in spectra)
        for i, wavelength in enumerate(wavelengths):
            writer.writerow([f"{wavelength:.3f}", *[f"{c[i] + noise * peak * rng.standard_normal():.6g}" for c in columns]])


@dataclass
class DisplayCapture:
    root: Path
    images: Path
    references: List[Path]
    reference_white: Path
    patch_box: Tuple[int, int, int, int]
    truth: Path
    curved_patch_box: Optional[Tuple[int, int, int, int]] = None
    """With ``reflective_ball``: a box on the ball, a reflective but curved patch (which the patch transfer cannot handle)."""


def random_mixtures(rng: np.random.Generator, count: int, num_primaries: int, low: float = 0.35, high: float = 1.0) -> np.ndarray:
    """Coefficients cycling through one primary, two, and all of them, at random intensities."""
    out = np.zeros((count, num_primaries))
    for i in range(count):
        k = 1 + i % min(3, num_primaries)
        on = rng.choice(num_primaries, size=k, replace=False) if k > 1 else [i % num_primaries]
        out[i, on] = rng.uniform(low, high, size=len(on))
    return out


def render_display_capture(
    out: Path,
    scene: str = "cube-and-ball",
    resolution: int = 256,
    num_views: int = 12,
    samples_per_side: int = 1,
    seed: int = 0,
    patch_size: int = 0,
    headroom: float = 0.9,
    srgb: bool = False,
    coefficients: Optional[np.ndarray] = None,
    progress: bool = False,
    reflective_ball: bool = False,
) -> DisplayCapture:
    """Render a display capture (see the module docstring); ``patch_size`` 0: an eighth of the resolution.

    ``reflective_ball`` (cube-and-ball): the ball's fluorescent base becomes the cube's white paper, so
    the ball is a purely reflective, textured sphere; ``curved_patch_box`` then marks a box on it.
    """
    out = Path(out)
    config = SynthConfig(scene=scene, rig="display", resolution=resolution, num_train_views=num_views, num_test_views=1,
                         samples_per_side=samples_per_side, seed=seed, progress=False, contact_sheet=False)
    setup = SynthSetup.from_config(config)
    if reflective_ball:
        objects = {o.name: o for o in setup.scene.objects}
        if "ball" not in objects or "cube" not in objects:
            raise ValueError(f"reflective_ball needs the cube-and-ball scene, not {scene!r}")
        objects["ball"].base_material = objects["cube"].base_material  # white paper: purely reflective
    rig = setup.rig
    rng = np.random.default_rng([seed, 7])
    if coefficients is None:
        coefficients = random_mixtures(rng, num_views, len(rig.primaries))
    views = [v for v in setup.cameras if v.startswith("train_")]
    frames: Dict[str, np.ndarray] = {}
    cameras: Dict[str, list] = {}
    for i, view_id in enumerate(views):
        view = setup.render(view_id)
        stack = view.images(rig.primary_spectra)
        frames[f"frame_{i:03d}.png"] = np.einsum("c,chwk->hwk", coefficients[i], stack)
        cameras[f"frame_{i:03d}.png"] = setup.cameras[view_id].camera_to_world.tolist()
        if progress:
            print(f"rendered {view_id}", flush=True)
    ref_camera = reference_camera(setup, resolution)
    ref_view = setup.render(ref_camera)
    ref_stack = ref_view.images(rig.primary_spectra)
    white = ref_view.image(rig.light("W").spectrum)
    box = floor_patch_box(ref_view, patch_size or max(8, resolution // 8))
    curved_box = sphere_patch_box(ref_view, *CUBE_AND_BALL_BALL, size=max(4, resolution // 6)) if reflective_ball else None
    exposure = headroom / max(max(float(f.max()) for f in frames.values()), float(ref_stack.max()), float(white.max()))
    write = _write_srgb8 if srgb else _write_png16
    suffix = ".png"
    for name, image in frames.items():
        write(out / "images" / name, image * exposure)
    references = []
    for primary, image in zip(rig.primaries, ref_stack):
        path = out / "references" / f"ref_{primary}{suffix}"
        write(path, image * exposure)
        references.append(path)
    white_path = out / "references" / f"ref_W{suffix}"
    write(white_path, white * exposure)
    spectrometer_csv(out / "spectra" / "display_primaries.csv", rig.primaries, rig.primary_spectra)
    truth = {
        "rig": "display",
        "scene": scene,
        "primaries": rig.primaries,
        "exposure": exposure,
        "intrinsics": ref_camera.intrinsics_json(),
        "cameras": cameras,
        "coefficients": {name: coefficients[i].tolist() for i, name in enumerate(frames)},
        "reference_camera": ref_camera.camera_to_world.tolist(),
        "patch_box": list(box),
        "curved_patch_box": None if curved_box is None else list(curved_box),
        "encoding": "srgb" if srgb else "linear",
    }
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return DisplayCapture(out, out / "images", references, white_path, box, out / "truth.json", curved_box)


def render_references(data: Path, out: Path, patch_size: int = 0, azimuth_deg: float = 8.0) -> Dict[str, object]:
    """Reference images (each primary, and W) of a generated display data set, at its exposure, and a patch box."""
    data, out = Path(data), Path(out)
    setup = SynthSetup.from_dataset(data)
    if setup.rig.name != "display":
        raise ValueError(f"{data}: references are for display data sets, this one is {setup.rig.name}")
    camera = reference_camera(setup, setup.config.resolution, azimuth_deg=azimuth_deg)
    view = setup.render(camera)
    stack = view.images(setup.rig.primary_spectra) * setup.exposure
    white = view.image(setup.rig.light("W").spectrum) * setup.exposure
    write = _write_srgb8 if setup.config.srgb else _write_png16
    paths = []
    for primary, image in zip(setup.rig.primaries, stack):
        paths.append(out / f"ref_{primary}.png")
        write(paths[-1], image)
    write(out / "ref_W.png", white)
    box = floor_patch_box(view, patch_size or max(8, setup.config.resolution // 8))
    info = {"references": [str(p) for p in paths], "reference_white": str(out / "ref_W.png"), "patch_box": list(box),
            "reference_camera": camera.camera_to_world.tolist(), "clipped_fraction_white": float(np.mean(white >= 1.0))}
    (out / "references.json").write_text(json.dumps(info, indent=2))
    return info


@dataclass
class LightStageCapture:
    root: Path
    images: Path
    sync: Path
    primary_spectra: Path
    target_spectra: Path
    poses: Path
    truth: Path


def render_lightstage_capture(
    out: Path,
    scene: str = "cube-and-ball",
    resolution: int = 64,
    num_views: int = 8,
    num_target_frames: int = 2,
    samples_per_side: int = 1,
    seed: int = 0,
    led_peaks_nm: Optional[Tuple[float, ...]] = (365.0, 405.0, 450.0, 520.0, 590.0, 630.0),
    targets: Sequence[str] = ("D65", "A"),
    headroom: float = 0.9,
) -> LightStageCapture:
    """Render a light-stage capture (see the module docstring); the last ``num_target_frames`` views are lit by target lights."""
    out = Path(out)
    config = SynthConfig(scene=scene, rig="lightstage", resolution=resolution, num_train_views=num_views, num_test_views=1,
                         samples_per_side=samples_per_side, seed=seed, led_peaks_nm=led_peaks_nm, progress=False, contact_sheet=False)
    setup = SynthSetup.from_config(config)
    rig = setup.rig
    rng = np.random.default_rng([seed, 11])
    num_led_frames = num_views - num_target_frames
    coefficients = np.zeros((num_views, len(rig.primaries)))
    for i in range(num_led_frames):
        on = rng.choice(len(rig.primaries), size=1 + i % 3, replace=False)
        coefficients[i, on] = np.round(rng.uniform(0.3, 1.0, size=len(on)), 3)
    target_spectra = np.stack([named_light(t) for t in targets])
    # as bright as the LEDs on a white reflector, like the generator's test lights
    from fluonerf_ns.spectra.camera import camera_response

    reference = max(camera_response(s, setup.sensitivities).max() for s in rig.primary_spectra)
    target_spectra = np.stack([s * reference / camera_response(s, setup.sensitivities).max() for s in target_spectra])
    views = [v for v in setup.cameras if v.startswith("train_")]
    images, cameras, lights = {}, {}, {}
    for i, view_id in enumerate(views):
        view = setup.render(view_id)
        name = f"frame_{i:03d}.png"
        if i < num_led_frames:
            images[name] = np.einsum("c,chwk->hwk", coefficients[i], view.images(rig.primary_spectra))
            lights[name] = {p: float(c) for p, c in zip(rig.primaries, coefficients[i]) if c > 0}
        else:
            target = targets[(i - num_led_frames) % len(targets)]
            images[name] = view.image(target_spectra[list(targets).index(target)])
            lights[name] = {target: 1.0}
        cameras[name] = setup.cameras[view_id].camera_to_world.tolist()
    exposure = headroom / max(float(im.max()) for im in images.values())
    for name, image in images.items():
        _write_png16(out / "images" / name, image * exposure)
    sync = out / "sync.csv"
    with open(sync, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["frame", "led", "intensity"])
        for name, on in lights.items():
            for led, value in on.items():
                writer.writerow([Path(name).stem, led, f"{value:g}"])
    spectrometer_csv(out / "spectra" / "leds.csv", rig.primaries, rig.primary_spectra, seed=seed)
    spectrometer_csv(out / "spectra" / "targets.csv", list(targets), target_spectra, seed=seed + 1)
    intrinsics = setup.cameras[views[0]].intrinsics_json()
    poses = dict(intrinsics)
    poses["frames"] = [{"file_path": f"images/{n}", "transform_matrix": c} for n, c in cameras.items()]
    (out / "poses.json").write_text(json.dumps(poses, indent=2))
    truth = {"rig": "lightstage", "primaries": rig.primaries, "exposure": exposure, "cameras": cameras, "lights": lights,
             "primary_spectra": rig.primary_spectra.tolist(), "target_spectra": {t: s.tolist() for t, s in zip(targets, target_spectra)}}
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return LightStageCapture(out, out / "images", sync, out / "spectra" / "leds.csv", out / "spectra" / "targets.csv", out / "poses.json", out / "truth.json")


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    display = sub.add_parser("display", help="render a display capture")
    display.add_argument("--out", type=Path, required=True)
    display.add_argument("--scene", default="cube-and-ball")
    display.add_argument("--resolution", type=int, default=256)
    display.add_argument("--num-views", type=int, default=12)
    display.add_argument("--samples-per-side", type=int, default=1)
    display.add_argument("--seed", type=int, default=0)
    display.add_argument("--srgb", action="store_true")
    display.add_argument("--reflective-ball", action="store_true", help="a purely reflective ball, and a curved patch box on it")
    stage = sub.add_parser("lightstage", help="render a light-stage capture")
    stage.add_argument("--out", type=Path, required=True)
    stage.add_argument("--resolution", type=int, default=64)
    stage.add_argument("--num-views", type=int, default=8)
    refs = sub.add_parser("references", help="render reference images for a generated display data set")
    refs.add_argument("--data", type=Path, required=True)
    refs.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    if args.command == "display":
        capture = render_display_capture(args.out, args.scene, args.resolution, args.num_views, args.samples_per_side, args.seed, srgb=args.srgb, progress=True, reflective_ball=args.reflective_ball)
        print(f"wrote {capture.root}; patch box {' '.join(map(str, capture.patch_box))}"
              + (f"; curved patch box (ball) {' '.join(map(str, capture.curved_patch_box))}" if capture.curved_patch_box else ""))
    elif args.command == "lightstage":
        capture = render_lightstage_capture(args.out, resolution=args.resolution, num_views=args.num_views)
        print(f"wrote {capture.root}")
    else:
        info = render_references(args.data, args.out)
        print(json.dumps(info, indent=2))


if __name__ == "__main__":
    main()
