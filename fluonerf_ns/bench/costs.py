"""fluonerf-costs: what training, rendering and relighting cost, measured in this process.

    fluonerf-costs --output-dir outputs/costs

Generates one scene twice, under the display (3 primaries, C, M, Y) and under the light stage (12
LEDs, one per frame), then measures, each as wall and CPU seconds (``time.process_time``: every
thread of this process) beside the load average:

- training: seconds per iteration at a fixed rays-per-batch, 12 primaries against 3, with and
  without head skipping (``skip_inactive_heads``). The four settings advance in interleaved
  slices after a few warm-up iterations, so a slow-down of a shared machine hits each alike; the
  figure is the median iteration. Iterations go through nerfstudio's own ``Trainer.train_iteration``
  (``bench/runner.py``), optimizers and callbacks included.
- rendering: per ray, an eval view rendered without gradients (the C primary images, what a
  relit frame needs once) against a training iteration (forward and backward) per ray; and K
  lights composed from one field evaluation (Σ_c a_c·rgb_c, display transform, 8-bit) against one.
- the viewer: a light change at the viewer's resolution (``--viewer-max-res``), split into the
  light fit, the recomposition of the cached primaries and the JPEG encoding the viewer sends
  (viser's own encoder, nerfstudio's quality 75). The browser's part (websocket, decoding,
  painting) is not in these figures; when ``tests/test_viewer_browser.py`` has left its report
  (``--viewer-report``), its latency split is printed beside them.

Prints a table (Markdown) and writes ``OUTPUT_DIR/costs.json`` and ``OUTPUT_DIR/record.json`` (the table as a
run record for docs/records/).
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Literal, Optional, Sequence, Tuple

import numpy as np
import torch
import tyro

from fluonerf_ns.rigs import RIGS as RIG_ENTRIES
from fluonerf_ns.synth.scenes import SceneName

RIGS = {name: RIG_ENTRIES[name].num_primaries for name in ("display", "lightstage")}
"""The two rigs compared (``fluonerf_ns.rigs``) and their number of primaries."""


@dataclass
class Clock:
    """Wall and CPU seconds of repeated measurements of one thing."""

    wall_s: List[float] = field(default_factory=list)
    cpu_s: List[float] = field(default_factory=list)

    def time(self, function: Callable[[], object]) -> object:
        wall, cpu = time.perf_counter(), time.process_time()
        result = function()
        _sync()
        self.wall_s.append(time.perf_counter() - wall)
        self.cpu_s.append(time.process_time() - cpu)
        return result

    def median(self) -> Tuple[float, float]:
        return statistics.median(self.wall_s), statistics.median(self.cpu_s)


def _sync() -> None:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def viewer_image_size(max_res: int, aspect: float) -> Tuple[int, int]:
    """(height, width) nerfstudio's viewer renders at its high resolution for a view of ``aspect``."""
    height, width = max_res, int(max_res * aspect)
    if width > max_res:
        width, height = max_res, int(max_res / aspect)
    return height, width


def viewer_camera(train_cameras, max_res: int, aspect: float, index: int = 0):
    """A camera like the viewer's: a training camera's pose and vertical field of view, no light metadata."""
    from nerfstudio.cameras.cameras import CameraType
    from nerfstudio.viewer.utils import CameraState, get_camera

    camera = train_cameras[index : index + 1]
    fov = 2.0 * math.atan(float(camera.height[0, 0]) / (2.0 * float(camera.fy[0, 0])))
    height, width = viewer_image_size(max_res, aspect)
    state = CameraState(fov=fov, aspect=aspect, c2w=camera.camera_to_worlds[0].double(), camera_type=CameraType.PERSPECTIVE)
    return get_camera(state, height, width)


def summarise(measured: Dict, num_lights: int) -> Dict[str, float]:
    """The derived figures: ratios, per-ray costs and the K-light cost, from the measured medians.

    ``measured`` holds ``training[<rig>][skip|all_heads] = (wall_s, cpu_s)`` per iteration,
    ``rays_per_batch``, ``render = {wall_s, cpu_s, rays}`` of one eval view's primaries and
    ``compose = (wall_s, cpu_s)`` per light of that view.
    """
    training, render, rays = measured["training"], measured["render"], measured["rays_per_batch"]
    out: Dict[str, float] = {}
    for mode in ("skip", "all_heads"):
        for clock, index in (("wall", 0), ("cpu", 1)):
            out[f"ratio_12_vs_3_{mode}_{clock}"] = training["lightstage"][mode][index] / training["display"][mode][index]
    for rig in RIGS:
        for clock, index in (("wall", 0), ("cpu", 1)):
            out[f"skip_speedup_{rig}_{clock}"] = training[rig]["all_heads"][index] / training[rig]["skip"][index]
    for clock, index in (("wall", 0), ("cpu", 1)):
        train_per_ray = training["lightstage"]["skip"][index] / rays
        render_per_ray = render[f"{clock}_s"] / render["rays"]
        out[f"train_ms_per_ray_{clock}"] = 1000 * train_per_ray
        out[f"render_ms_per_ray_{clock}"] = 1000 * render_per_ray
        out[f"render_vs_train_per_ray_{clock}"] = render_per_ray / train_per_ray
        field_s, compose_s = render[f"{clock}_s"], measured["compose"][index]
        out[f"k_lights_frame_s_{clock}"] = field_s + num_lights * compose_s
        out[f"k_lights_vs_one_{clock}"] = (field_s + num_lights * compose_s) / (field_s + compose_s)
        out[f"k_lights_vs_k_renders_{clock}"] = (field_s + num_lights * compose_s) / (num_lights * (field_s + compose_s))
    return out


def _cpu_name() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _say(message: str) -> None:
    from nerfstudio.utils.rich_utils import CONSOLE

    CONSOLE.log(f"fluonerf-costs: {message}")


def _row(what: str, wall: float, cpu: float, unit: str, note: str = "") -> str:
    return f"| {what} | {wall:.4g} | {cpu:.4g} | {unit} | {note} |"


def format_table(result: Dict) -> str:
    """The cost table (Markdown) of a result as ``CostsCommand.run`` returns it."""
    m, s, k = result["measured"], result["summary"], result["settings"]["num_lights"]
    rays = m["rays_per_batch"]
    lines = ["| cost | wall | CPU | unit | note |", "| --- | ---: | ---: | --- | --- |"]
    for rig, count in RIGS.items():
        for mode, label in (("skip", "skipping inactive heads"), ("all_heads", "all heads")):
            wall, cpu = m["training"][rig][mode]
            lines.append(_row(f"training, {count} primaries ({rig}), {label}", wall, cpu, "s/iteration", f"{rays} rays/batch"))
    for mode, label in (("skip", "skipping"), ("all_heads", "all heads")):
        lines.append(_row(f"12 vs 3 primaries, {label}", s[f"ratio_12_vs_3_{mode}_wall"], s[f"ratio_12_vs_3_{mode}_cpu"], "×", "goal ≤ 1.5×"))
    lines.append(_row("training per ray (forward + backward, 12 primaries, skipping)", s["train_ms_per_ray_wall"], s["train_ms_per_ray_cpu"], "ms/ray"))
    render = m["render"]
    lines.append(_row(f"rendering per ray (eval, no grad, {render['width']}×{render['height']} view)", s["render_ms_per_ray_wall"], s["render_ms_per_ray_cpu"], "ms/ray", "the 12 primaries"))
    lines.append(_row("rendering / training per ray", s["render_vs_train_per_ray_wall"], s["render_vs_train_per_ray_cpu"], "×"))
    lines.append(_row("field evaluation of one view (12 primaries, once per frame)", render["wall_s"], render["cpu_s"], "s/frame"))
    lines.append(_row("compose one light (Σ a_c·rgb_c, display transform, 8-bit)", m["compose"][0], m["compose"][1], "s/light"))
    lines.append(_row(f"{k} lights per frame against one", s["k_lights_vs_one_wall"], s["k_lights_vs_one_cpu"], "×"))
    lines.append(_row(f"{k} lights per frame against {k} separate renders", s["k_lights_vs_k_renders_wall"], s["k_lights_vs_k_renders_cpu"], "×"))
    viewer = m["viewer"]
    size = f"{viewer['width']}×{viewer['height']}"
    lines.append(_row(f"viewer: view change (field + recomposition, {size})", *viewer["full_render"], "s/frame"))
    for key, label in (("fit", "light fit"), ("recompose", "recomposition"), ("encode", "JPEG encoding (q 75)"), ("light_change", "light change, in process")):
        lines.append(_row(f"viewer: {label} ({size})", *viewer[key], "s", "browser not included" if key == "light_change" else ""))
    return "\n".join(lines)


def _browser_lines(report: Dict) -> List[str]:
    lines = []
    for name, split in report.get("latency_s", {}).items():
        parts = ", ".join(f"{key} {value:.3f} s" for key, value in split.items() if isinstance(value, (int, float)))
        lines.append(f"browser ({name}): {parts}")
    return lines


@dataclass
class CostsCommand:
    """Measure what training, rendering and a light change in the viewer cost (wall and CPU seconds)."""

    output_dir: Path = Path("outputs/costs")
    """Where the generated scenes, the runs' configs and costs.json go."""
    scene: SceneName = "pumpkin"
    """The scene, generated under both rigs."""
    resolution: int = 64
    """Image side of the generated scenes (pixels)."""
    num_train_views: int = 24
    """Training views of each generated scene."""
    method: Literal["fluonerf-cpu", "fluonerf", "fluonerf-vanilla"] = "fluonerf-cpu"
    """The method whose costs are measured."""
    rays_per_batch: int = 1024
    """Rays per training batch (the same for both rigs)."""
    warmup_iterations: int = 2
    """Untimed iterations per setting before the timed ones."""
    iterations: int = 20
    """Timed iterations per setting (median reported)."""
    slice_iterations: int = 5
    """The settings take turns every this many iterations."""
    render_repeats: int = 3
    """Renders of the eval view (median)."""
    num_lights: int = 8
    """K, the lights composed from one field evaluation."""
    viewer_max_res: Optional[int] = None
    """The viewer's "Max res" (longer image side) of the viewer measurement (default: 512, nerfstudio's,
    on a GPU; on CPU the panel's cap, ``viewer.controls.CPU_MAX_RES``)."""
    viewer_aspect: float = 4.0 / 3.0
    """Width / height of the browser's view."""
    light_repeats: int = 5
    """Light changes timed in the viewer measurement (median)."""
    viewer_report: Path = Path("test-artifacts/viewer/report.json")
    """tests/test_viewer_browser.py's report: its browser latency split is shown when the file exists."""
    device: Literal["cpu", "cuda"] = "cpu"
    """Where to train and render."""
    threads: int = 1
    """torch CPU threads (0: torch's default). One, as the bench's workers: on a loaded 2-core machine two
    threads per process ran several times slower per iteration."""
    seed: int = 0
    """Seed of the scenes and of the runs."""

    def main(self) -> None:
        warnings.filterwarnings("ignore", message="Using a non-tuple sequence for multidimensional indexing")
        result = self.run()
        print(self.report(result))

    def max_res(self) -> int:
        from fluonerf_ns.viewer.controls import CPU_MAX_RES

        if self.viewer_max_res is not None:
            return self.viewer_max_res
        return CPU_MAX_RES if self.device == "cpu" else 512

    def report(self, result: Dict) -> str:
        m = result["machine"]
        head = (
            f"{self.method}, scene {self.scene} at {self.resolution} px, {self.rays_per_batch} rays/batch, "
            f"{self.iterations} timed iterations per setting; {m['device']}, {m['torch_threads']} torch threads, "
            f"{m['cpu_count']} CPUs, load average {m['load_before'][0]:.1f} before / {m['load_after'][0]:.1f} after"
        )
        lines = [head, "", format_table(result)]
        if result.get("browser"):
            lines += ["", f"from {self.viewer_report}:"] + _browser_lines(result["browser"])
        else:
            lines += ["", f"no {self.viewer_report}: the browser's part of a light change is not included"]
        return "\n".join(lines)

    def _scene(self, rig: str) -> Path:
        from fluonerf_ns.bench.presets import SceneSpec
        from fluonerf_ns.bench.worker import ensure_scene

        folder = self.output_dir / "scenes" / f"{self.scene}-{rig}"
        spec = SceneSpec(f"{self.scene}-{rig}", self.scene, rig, self.resolution, self.num_train_views, 2, seed=self.seed)
        ensure_scene(spec, folder)
        return folder

    def _runs(self, budget: int) -> Dict[str, object]:
        from nerfstudio.configs.method_configs import all_methods

        from fluonerf_ns.bench.runner import TrainingRun, prepare_config

        runs = {}
        for rig in RIGS:
            config = prepare_config(
                all_methods[self.method], self._scene(rig), self.output_dir / "runs", f"{self.scene}-{rig}",
                self.method, budget, self.rays_per_batch, self.device, self.seed,
            )
            runs[rig] = TrainingRun(f"{rig}", config)
        return runs

    def _training(self, runs) -> Dict[str, Dict[str, Tuple[float, float]]]:
        settings = [(rig, mode) for rig in RIGS for mode in ("skip", "all_heads")]
        clocks = {setting: Clock() for setting in settings}

        def step(rig: str, mode: str, timed: bool) -> None:
            run = runs[rig]
            run.pipeline.model.config.skip_inactive_heads = mode == "skip"
            if timed:
                clocks[(rig, mode)].time(lambda: run.train(1))
            else:
                run.train(1)

        for rig, mode in settings:
            for _ in range(self.warmup_iterations):
                step(rig, mode, timed=False)
        done = 0
        while done < self.iterations:
            chunk = min(self.slice_iterations, self.iterations - done)
            for rig, mode in settings:
                for _ in range(chunk):
                    step(rig, mode, timed=True)
            done += chunk
        for run in runs.values():
            run.pipeline.model.config.skip_inactive_heads = True
        result: Dict[str, Dict[str, Tuple[float, float]]] = {rig: {} for rig in RIGS}
        for (rig, mode), clock in clocks.items():
            result[rig][mode] = clock.median()
        return result

    def _render(self, pipeline) -> Tuple[Dict, Tuple[float, float]]:
        from fluonerf_ns.lights.compose import compose, unpack_primary_stack
        from fluonerf_ns.lights.names import PRIMARY_STACK
        from fluonerf_ns.render.trajectory import to_uint8

        model = pipeline.model.eval()
        camera, _ = pipeline.datamanager.eval_dataloader.get_camera(image_idx=0)
        camera = camera.to(model.device)

        def field_pass():
            with torch.no_grad(), model.primary_stack():
                return model.get_outputs_for_camera(camera)[PRIMARY_STACK]

        field_pass()  # warm-up
        clock = Clock()
        for _ in range(self.render_repeats):
            stack = clock.time(field_pass)
        height, width = stack.shape[:2]
        primaries = unpack_primary_stack(stack, model.num_primaries)
        generator = torch.Generator().manual_seed(self.seed)
        lights = torch.rand(self.num_lights, model.num_primaries, generator=generator).to(primaries)

        def compose_all():
            with torch.no_grad():
                for coeffs in lights:
                    to_uint8(model.encode_for_display(compose(primaries, coeffs), coeffs).cpu().float().numpy())

        compose_all()  # warm-up
        compose_clock = Clock()
        for _ in range(self.render_repeats):
            compose_clock.time(compose_all)
        wall, cpu = clock.median()
        compose_wall, compose_cpu = compose_clock.median()
        render = {"wall_s": wall, "cpu_s": cpu, "rays": int(height * width), "width": int(width), "height": int(height)}
        return render, (compose_wall / self.num_lights, compose_cpu / self.num_lights)

    def _viewer(self, pipeline) -> Dict:
        from viser._scene_api import _encode_image_binary  # what ViserServer.set_background_image encodes with

        from fluonerf_ns.viewer.relight import SOURCE_LED, SOURCE_MANUAL

        model = pipeline.model.eval()
        panel = model.relighting_panel
        panel.attach(model)
        cameras = pipeline.datamanager.train_dataparser_outputs.cameras
        camera = viewer_camera(cameras, self.max_res(), self.viewer_aspect).to(model.device)
        clocks = {key: Clock() for key in ("full_render", "fit", "recompose", "encode", "light_change")}
        with torch.no_grad():
            model.get_outputs_for_camera(viewer_camera(cameras, 32, self.viewer_aspect).to(model.device))  # warm-up
            panel.cache.clear()
            outputs = clocks["full_render"].time(lambda: model.get_outputs_for_camera(camera))
            outputs["rgb"]
            if panel.last_frame.get("kind") != "full render":
                raise RuntimeError(f"the viewer measurement expected a full render, the panel made {panel.last_frame}")
            spectral = panel.relighter.spectral
            for index, peak in enumerate(np.linspace(420.0, 660.0, self.light_repeats + 1)):
                if spectral:
                    change = dict(source=SOURCE_LED, led_peak_nm=float(peak))
                else:
                    weight = 0.2 + 0.6 * index / max(self.light_repeats, 1)
                    change = dict(source=SOURCE_MANUAL, manual_weights=(weight,) + (0.5,) * (model.num_primaries - 1))
                timed = index > 0  # the first change warms up
                start = (time.perf_counter(), time.process_time())
                parts = {}
                parts["fit"] = Clock()
                parts["fit"].time(lambda: panel.set_choice(**change))
                parts["recompose"] = Clock()
                image = parts["recompose"].time(lambda: model.get_outputs_for_camera(camera)["rgb"])
                parts["encode"] = Clock()
                parts["encode"].time(lambda: _encode_image_binary(image.cpu().numpy(), "jpeg", 75))
                if panel.last_frame.get("kind") != "recomposed":
                    raise RuntimeError(f"a light change should recompose, the panel made {panel.last_frame}")
                if timed:
                    for key, clock in parts.items():
                        clocks[key].wall_s += clock.wall_s
                        clocks[key].cpu_s += clock.cpu_s
                    clocks["light_change"].wall_s.append(time.perf_counter() - start[0])
                    clocks["light_change"].cpu_s.append(time.process_time() - start[1])
        height, width = int(camera.height[0, 0]), int(camera.width[0, 0])
        result: Dict = {key: clock.median() for key, clock in clocks.items()}
        result.update(width=width, height=height, rays=width * height, light="LED peak" if spectral else "hand-set weights")
        return result

    def run(self) -> Dict:
        if self.threads:
            torch.set_num_threads(self.threads)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        load_before = os.getloadavg()
        wall, cpu = time.perf_counter(), time.process_time()
        budget = self.warmup_iterations * 2 + self.iterations * 2 + 1
        _say("scenes and pipelines")
        runs = self._runs(budget)
        _say(f"training, {4 * (self.warmup_iterations + self.iterations)} iterations in all")
        measured: Dict = {"rays_per_batch": self.rays_per_batch, "training": self._training(runs)}
        stage = runs["lightstage"].pipeline
        _say("rendering and composing")
        measured["render"], measured["compose"] = self._render(stage)
        _say(f"the viewer's light change at max res {self.max_res()}")
        measured["viewer"] = self._viewer(stage)
        browser = None
        if self.viewer_report.is_file():
            browser = json.loads(self.viewer_report.read_text())
            browser = {"latency_s": browser.get("latency_s", {})}
        result = {
            "settings": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()},
            "machine": {
                "device": torch.cuda.get_device_name() if self.device == "cuda" else _cpu_name(),
                "cpu_count": os.cpu_count(),
                "torch_threads": torch.get_num_threads(),
                "load_before": list(load_before),
                "load_after": list(os.getloadavg()),
                "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
                "total_wall_s": time.perf_counter() - wall,
                "total_cpu_s": time.process_time() - cpu,
            },
            "measured": measured,
            "summary": summarise(measured, self.num_lights),
            "browser": browser,
        }
        target = self.output_dir / "costs.json"
        temporary = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        temporary.write_text(json.dumps(result, indent=1))
        os.replace(temporary, target)
        self.write_record(result)
        return result

    def write_record(self, result: Dict) -> None:
        """OUTPUT_DIR/record.json: the cost table as a run record (the format of docs/records/)."""
        import sys

        from fluonerf_ns.utils.records import table_record, write_record

        rows = [[cell.strip() for cell in line.strip().strip("|").split(" | ")] for line in format_table(result).splitlines()[2:]]
        rows = [[what, float(wall), float(cpu), unit, note] for what, wall, cpu, unit, note in rows]
        title = (f"Costs of {self.method}: training, rendering and a viewer light change "
                 f"({self.scene} at {self.resolution} px, {result['machine']['torch_threads']} torch thread(s))")
        notes = ("Medians of interleaved measurements in one process; CPU seconds are the figure to compare on a shared machine. "
                 "The viewer rows are the panel's own path in process: the browser's part is not included.")
        write_record(table_record("Costs", title, ["fluonerf-costs", *sys.argv[1:]], ["cost", "wall", "CPU", "unit", "note"], rows,
                                  self.device, notes, order=30), self.output_dir / "record.json")


def entrypoint(argv: Optional[Sequence[str]] = None) -> None:
    tyro.cli(CostsCommand, args=argv).main()


if __name__ == "__main__":
    entrypoint()
