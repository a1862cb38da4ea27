"""``fluonerf-render``: ns-render's camera-path, interpolate and spiral, relit under any lights.

Each subcommand is ns-render's own class (same options, same defaults) with light options added.
Without any light (no ``--light``, no ``--light-sweep``, no lights in the camera path) it runs
ns-render's own code unchanged. With lights, every frame is one field evaluation of all the
primaries, recomposed for each light: one output per light (``--layout separate``) or all side
by side (``--layout side-by-side``). Lights may change along the path: ``--light-sweep`` or light
keyframes in the camera-path JSON (see docs/rendering.md).

    fluonerf-render spiral --load-config outputs/.../config.yml --light D65 A blackbody:3000
    fluonerf-render interpolate --load-config ... --light-sweep led:380:700 --label-lights
    fluonerf-render camera-path --load-config ... --camera-path-filename path_with_lights.json
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Literal, Optional, Tuple, Union

import tyro
from typing_extensions import Annotated

from nerfstudio.scripts.render import RenderCameraPath, RenderInterpolated, SpiralRender
from nerfstudio.utils import colormaps
from nerfstudio.utils.rich_utils import CONSOLE
from rich.markup import escape

from fluonerf_ns.utils.ffmpeg import ensure_ffmpeg_on_path
from fluonerf_ns.render.light_interpolation import LightKey, lights_at
from fluonerf_ns.render.light_keyframes import (
    camera_path_frame_positions,
    camera_path_light_keys,
    parse_sweep,
    sweep_positions,
)
from fluonerf_ns.render.light_options import LightOptions, poor_fit_messages
from fluonerf_ns.render.light_power import Normalization
from fluonerf_ns.render.light_tracks import LightTrack, make_track, unique_labels
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.errors import LightSpecError
from fluonerf_ns.render.trajectory import RenderResult, render_relit_trajectory


@dataclass
class RelightOptions(LightOptions):
    """Options fluonerf-render adds to ns-render's."""

    light_sweep: List[str] = field(default_factory=list)
    """Lights that change from the first frame to the last: led:380:700[:half width nm] (an LED's peak), blackbody:2000:9000 (a temperature), or LIGHT~LIGHT[~LIGHT...] through any lights, evenly spaced."""
    layout: Literal["separate", "side-by-side"] = "separate"
    """With several lights: one output per light (<output>_<light>), or one output with the lights side by side."""
    label_lights: bool = False
    """Write the current light's name on each frame."""
    timing: bool = False
    """Print the time per frame: field evaluation, composition per light, writing."""
    crf: Optional[float] = None
    """H.264 constant rate factor of MP4 outputs (lower is better; 0 lossless luma); default: mediapy's."""


@contextlib.contextmanager
def staged_outputs(output_path: Path) -> Iterator[Path]:
    """Render into a fresh hidden folder beside ``output_path``; on success, move what was written there into place.

    Yields the path to render to (``output_path``'s name inside the staging folder). Every output
    that is moved replaces the earlier one of the same name whole, so an image folder never keeps
    stale frames of a longer earlier render, and a failed or interrupted render leaves the earlier
    outputs as they were (and nothing half-written).
    """
    output_path = Path(output_path)
    parent = output_path.parent
    parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{output_path.name}.partial-", dir=parent))
    try:
        yield staging / output_path.name
        for entry in sorted(staging.iterdir()):
            replace_path(entry, parent / entry.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def replace_path(source: Path, target: Path) -> None:
    """Move ``source`` (file or folder) to ``target``, replacing whatever was there (same file system)."""
    if target.is_dir() and not target.is_symlink():
        old = source.with_name(source.name + ".old")
        os.replace(target, old)  # the folder leaves whole and the new one takes its place
        os.replace(source, target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(source, target)


def _moved(paths: Dict[str, Path], staged: Path, final: Path) -> Dict[str, Path]:
    return {key: final.parent / Path(path).relative_to(staged.parent) for key, path in paths.items()}


def _no_flag(kind):
    return tyro.conf.FlagConversionOff[kind]


@dataclass
class _HiddenRenderFlags:
    """ns-render's options the three subcommands take but do not show (the first base: these win)."""

    render_nearest_camera: _no_flag(bool) = False  # type: ignore[valid-type]
    """Whether to render the nearest training camera to the rendered camera."""
    check_occlusions: _no_flag(bool) = False  # type: ignore[valid-type]
    """If true, checks line-of-sight occlusions when computing camera distance and rejects cameras not visible to each other"""
    colormap_options: _no_flag(colormaps.ColormapOptions) = colormaps.ColormapOptions()  # type: ignore[valid-type]
    """Colormap options."""


class _RelitMixin:
    """The light handling shared by the three subcommands (mixed into ns-render's classes)."""

    def _context(self, model) -> LightContext:
        return LightContext.from_model(model)

    def _relit_main(self, plain_main: Callable[[], None], path: Callable[[Any], Tuple[Any, float]]) -> None:
        """ns-render's ``plain_main`` when no light is asked for; else the cameras and seconds ``path(pipeline)``
        gives, rendered under the lights (a path of cameras without lights of its own)."""
        ensure_ffmpeg_on_path()
        if not self._relit_requested():
            return self._plain_ns_render(plain_main)
        self._check_supported()
        pipeline = _eval_setup(self.load_config, self.eval_num_rays_per_chunk, "test")  # type: ignore[attr-defined]
        cameras, seconds = path(pipeline)
        tracks = self._tracks(pipeline.model, int(cameras.size), None, Path.cwd())
        self._render(pipeline, cameras, tracks, seconds)

    def _tracks(self, model, num_frames: int, keys: Optional[List[LightKey]], base_dir: Path) -> List[LightTrack]:
        context = self._context(model)
        normalization: Normalization = self.light_normalization  # type: ignore[attr-defined]
        tracks: List[LightTrack] = []
        if keys:
            lights = lights_at(keys, camera_path_frame_positions(num_frames), context)
            tracks.append(make_track("path", lights, context, normalization))
        tracks += self.light_tracks(context, num_frames)  # type: ignore[attr-defined]
        for spec in self.light_sweep:  # type: ignore[attr-defined]
            sweep_keys, label = parse_sweep(spec, context, Path.cwd())
            lights = lights_at(sweep_keys, sweep_positions(num_frames), context)
            tracks.append(make_track(label, lights, context, normalization))
        unique_labels(tracks)
        for message in poor_fit_messages(tracks, context):
            CONSOLE.print(f"[yellow]{escape(message)}")
        return tracks

    def _plain_ns_render(self, main) -> None:
        """ns-render's own ``main``, its outputs staged and moved into place as ours are."""
        final = Path(self.output_path)  # type: ignore[attr-defined]
        with staged_outputs(final) as staged:
            self.output_path = staged  # type: ignore[attr-defined]
            try:
                main()
            finally:
                self.output_path = final  # type: ignore[attr-defined]
        CONSOLE.print(f"outputs moved into {escape(str(final.parent))} (the paths above were the staging folder)")

    def _display_config(self, model):
        """The model's display transform settings with --display / --white-balance applied."""
        return self.display_config(getattr(getattr(model, "display_transform", None), "config", None))  # type: ignore[attr-defined]

    def _relit_requested(self, keys: Optional[List] = None) -> bool:
        return bool(self.light or self.light_sweep or keys)  # type: ignore[attr-defined]

    def _check_supported(self) -> None:
        if self.render_nearest_camera or self.check_occlusions:
            raise LightSpecError(
                "--render-nearest-camera / --check-occlusions are not supported with lights; use ns-render for those"
            )

    def _render(self, pipeline, cameras, tracks: List[LightTrack], seconds: float, crop_data=None) -> RenderResult:
        output_path = Path(self.output_path)  # type: ignore[attr-defined]
        if self.output_format == "video" and output_path.suffix == "":  # type: ignore[attr-defined]
            output_path = output_path.with_suffix(".mp4")
        if self.camera_idx is not None:  # type: ignore[attr-defined]
            cameras.metadata = {"cam_idx": self.camera_idx}  # type: ignore[attr-defined]
        CONSOLE.print(
            f"[bold green]Rendering {cameras.size} frames under {len(tracks)} light(s): "
            + escape(", ".join(track.label for track in tracks))
        )
        with staged_outputs(output_path) as staged_path:
            result = render_relit_trajectory(
                pipeline,
                cameras,
                tracks,
                staged_path,
                rendered_output_names=self.rendered_output_names,  # type: ignore[attr-defined]
                layout=self.layout,  # type: ignore[attr-defined]
                output_format=self.output_format,  # type: ignore[attr-defined]
                image_format=self.image_format,  # type: ignore[attr-defined]
                jpeg_quality=self.jpeg_quality,  # type: ignore[attr-defined]
                seconds=seconds,
                rendered_resolution_scaling_factor=1.0 / self.downscale_factor,  # type: ignore[attr-defined]
                crop_data=crop_data,
                exposure=self.exposure,  # type: ignore[attr-defined]
                label_lights=self.label_lights,  # type: ignore[attr-defined]
                depth_near_plane=self.depth_near_plane,  # type: ignore[attr-defined]
                depth_far_plane=self.depth_far_plane,  # type: ignore[attr-defined]
                colormap_options=self.colormap_options,  # type: ignore[attr-defined]
                crf=self.crf,  # type: ignore[attr-defined]
                display_transform=self._display_config(pipeline.model),
            )
        result.outputs = _moved(result.outputs, staged_path, output_path)
        result.lights_file = _moved({"lights": result.lights_file}, staged_path, output_path)["lights"]
        _print_result(result, self.timing)  # type: ignore[attr-defined]
        return result


def _print_result(result: RenderResult, timing: bool) -> None:
    from rich import box, style
    from rich.panel import Panel
    from rich.table import Table

    table = Table(title=None, show_header=False, box=box.MINIMAL, title_style=style.Style(bold=True))
    for label, path in result.outputs.items():
        table.add_row(escape(label), escape(str(path)))
    table.add_row("lights", escape(str(result.lights_file)))
    CONSOLE.print(Panel(table, title="[bold][green]:tada: Render Complete :tada:[/bold]", expand=False))
    if timing:
        CONSOLE.print(result.stats.table())
        per_frame = result.stats.per_frame_ms()
        CONSOLE.print(
            f"timing: {result.stats.num_lights} light(s), {result.stats.width}x{result.stats.height}, "
            f"{result.stats.num_frames} frames: {per_frame['total']:.1f} ms/frame "
            f"(field {per_frame['field']:.1f}, compose {per_frame['compose_all_lights']:.1f}, write {per_frame['write']:.1f})",
            soft_wrap=True,
        )


def _eval_setup(config: Path, eval_num_rays_per_chunk: Optional[int], test_mode: str):
    from nerfstudio.utils.eval_utils import eval_setup

    _, pipeline, _, _ = eval_setup(config, eval_num_rays_per_chunk=eval_num_rays_per_chunk, test_mode=test_mode)
    return pipeline


@dataclass
class RelitCameraPath(_HiddenRenderFlags, RelightOptions, RenderCameraPath, _RelitMixin):
    """Render a camera path (from the viewer or written by hand); keyframes may carry lights."""

    lights_from_path: bool = True
    """Use the lights in the camera-path JSON (keyframes[k].light, camera_path[i].light, light_keyframes, light)."""

    def main(self) -> None:
        ensure_ffmpeg_on_path()
        camera_json = json.loads(Path(self.camera_path_filename).read_text(encoding="utf-8"))
        has_lights = self.lights_from_path and _json_has_lights(camera_json)
        if not self._relit_requested([True] if has_lights else None):
            return self._plain_ns_render(super().main)
        self._check_supported()
        from nerfstudio.cameras.camera_paths import get_path_from_json
        from nerfstudio.cameras.cameras import CameraType
        from nerfstudio.scripts.render import get_crop_from_json

        pipeline = _eval_setup(self.load_config, self.eval_num_rays_per_chunk, "inference")
        crop_data = get_crop_from_json(camera_json)
        cameras = get_path_from_json(camera_json)
        if cameras.camera_type[0] in (CameraType.OMNIDIRECTIONALSTEREO_L.value, CameraType.VR180_L.value):
            raise LightSpecError("stereo (ODS / VR180) camera paths are not supported with lights; use ns-render")
        keys = None
        if has_lights:
            keys = camera_path_light_keys(
                camera_json, self._context(pipeline.model), Path(self.camera_path_filename).parent,
                source=str(self.camera_path_filename),
            )
        tracks = self._tracks(pipeline.model, int(cameras.size), keys, Path(self.camera_path_filename).parent)
        self._render(pipeline, cameras, tracks, float(camera_json["seconds"]), crop_data)


def _json_has_lights(camera_json: dict) -> bool:
    if camera_json.get("light") is not None or camera_json.get("light_keyframes"):
        return True
    entries = list(camera_json.get("keyframes") or []) + list(camera_json.get("camera_path") or [])
    return any(isinstance(entry, dict) and entry.get("light") is not None for entry in entries)


@dataclass
class RelitInterpolated(_HiddenRenderFlags, RelightOptions, RenderInterpolated, _RelitMixin):
    """Render a trajectory that interpolates between training or eval cameras, under lights."""

    order_poses: _no_flag(bool) = False  # type: ignore[valid-type]
    """Whether to order camera poses by proximity."""

    def main(self) -> None:
        self._relit_main(super().main, self._path)

    def _path(self, pipeline):
        from nerfstudio.cameras.camera_paths import get_interpolated_camera_path

        dataset = pipeline.datamanager.eval_dataset if self.pose_source == "eval" else pipeline.datamanager.train_dataset
        assert dataset is not None
        cameras = dataset.cameras
        seconds = self.interpolation_steps * len(cameras) / self.frame_rate
        return get_interpolated_camera_path(cameras=cameras, steps=self.interpolation_steps, order_poses=self.order_poses), seconds


@dataclass
class RelitSpiral(_HiddenRenderFlags, RelightOptions, SpiralRender, _RelitMixin):
    """Render a spiral trajectory around the first eval camera, under lights."""


    def main(self) -> None:
        self._relit_main(super().main, self._path)

    def _path(self, pipeline):
        from fluonerf_ns.render.spiral import upright_spiral_path

        steps = int(self.frame_rate * self.seconds)
        camera_start, _ = pipeline.datamanager.eval_dataloader.get_camera(image_idx=0)
        return upright_spiral_path(camera_start, steps=steps, radius=self.radius), self.seconds  # nerfstudio's rolls


Commands = Union[
    Annotated[RelitCameraPath, tyro.conf.subcommand(name="camera-path")],
    Annotated[RelitInterpolated, tyro.conf.subcommand(name="interpolate")],
    Annotated[RelitSpiral, tyro.conf.subcommand(name="spiral")],
]


LIST_FLAGS = ("--light", "--light-sweep")


def gather_repeated_flags(args: List[str], flags=LIST_FLAGS) -> List[str]:
    """``--light D65 --light led:405`` as ``--light D65 led:405``: tyro keeps only the last of a repeated
    list flag, silently, so every occurrence's values are gathered into the first one."""
    tokens: List[str] = []
    for arg in args:
        name, equals, value = arg.partition("=")
        tokens += [name, value] if equals and name in flags else [arg]
    out: List[object] = []
    gathered: Dict[str, List[str]] = {}
    index = 0
    while index < len(tokens):
        token = tokens[index]
        if token not in flags:
            out.append(token)
            index += 1
            continue
        end = index + 1
        while end < len(tokens) and not tokens[end].startswith("--"):
            end += 1
        if token not in gathered:
            gathered[token] = []
            out += [token, gathered[token]]  # the list is filled by later occurrences too
        gathered[token].extend(tokens[index + 1 : end])
        index = end
    return [t for item in out for t in (item if isinstance(item, list) else [item])]


def entrypoint(args: Optional[List[str]] = None) -> None:
    """Entrypoint for ``fluonerf-render``."""
    tyro.extras.set_accent_color("bright_yellow")
    args = gather_repeated_flags(sys.argv[1:] if args is None else list(args))
    # nerfstudio's camera code trips this torch deprecation on every frame; it says nothing about the render
    warnings.filterwarnings("ignore", message="Using a non-tuple sequence for multidimensional indexing")
    command = tyro.cli(Commands, args=args)
    try:
        command.main()
    except LightSpecError as error:
        CONSOLE.print(f"[bold red]fluonerf-render: {escape(str(error))}", soft_wrap=True)
        sys.exit(2)


def get_parser_fn():
    """The parser, for documentation tools."""
    return tyro.extras.get_parser(Commands)  # noqa


if __name__ == "__main__":
    entrypoint()


__all__ = ["Commands", "RelitCameraPath", "RelitInterpolated", "RelitSpiral", "RelightOptions", "entrypoint"]
