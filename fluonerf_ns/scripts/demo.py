"""The main job: generate a synthetic fluorescent scene, train fluonerf, evaluate under novel lights,
render a relit result. CPU-sized by default (about 10 minutes on 2 cores; docs/results.md).

    fluonerf-demo                                  # pumpkin scene, display rig, 64 x 64
    fluonerf-demo --rig lightstage --scene cube-and-ball
    fluonerf-demo --method fluonerf --device cuda --resolution 256 --iterations 30000
    fluonerf-demo --method fluonerf-structured-cpu --model-options specular-start 0.02

Writes under --output-dir: the data set, the nerfstudio run, ``ns_eval.json`` (nerfstudio's
ns-eval), ``per_light_metrics.json`` / ``.md`` (per-light and masked metrics beside the oracle
ceiling), ``relit_view.png`` (a held-out view under every test light: ground truth, ours, error × 10) and
``record.json`` (the result in the format of docs/records/).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Literal, Optional

import numpy as np
import tyro
from rich.console import Console

from fluonerf_ns.rigs import DEFAULT_RIG, RigName
from fluonerf_ns.synth.scenes import SceneName

CONSOLE = Console()


def _cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and its finished children (ns-train, ns-eval)."""
    import resource

    return sum(u.ru_utime + u.ru_stime for u in (resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)))


def _tool(name: str) -> str:
    """A console script of this environment (ns-train, ns-eval, ...)."""
    candidate = Path(sys.executable).with_name(name)
    return str(candidate) if candidate.exists() else name


def _run(command: List[str], log: Path, run_dir: Optional[Path] = None, iterations: int = 0) -> None:
    """Run ``command`` with its output in ``log``; for ns-train (``run_dir``), show a progress bar meanwhile."""
    CONSOLE.print(f"[bold]$ {' '.join(command)}[/bold]  (log: {log})")
    with open(log, "w") as handle:
        process = subprocess.Popen(command, stdout=handle, stderr=subprocess.STDOUT, env=dict(os.environ))
        if run_dir is not None:
            _show_training_progress(process, run_dir, iterations)
        returncode = process.wait()
    if returncode != 0:
        tail = log.read_text()[-3000:]
        raise SystemExit(f"command failed ({returncode}): {' '.join(command)}\n{tail}")


class TrainingEvents:
    """Follows an ns-train run's tensorboard events file: the latest step, ETA and training-batch PSNR."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = Path(run_dir)
        self.loader = None
        self.step = -1
        self.eta_s: Optional[float] = None
        self.psnr_db: Optional[float] = None

    def update(self) -> "TrainingEvents":
        if self.loader is None:
            files = sorted(self.run_dir.glob("events.out.tfevents.*"))
            if not files:
                return self
            from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

            self.loader = EventFileLoader(str(files[-1]))
        for event in self.loader.Load():  # reads on from where the last call stopped
            for value in event.summary.value:
                number = value.simple_value if value.HasField("simple_value") else (value.tensor.float_val[0] if value.tensor.float_val else None)
                if number is None:
                    continue
                self.step = max(self.step, int(event.step))
                if value.tag == "ETA (time)":
                    self.eta_s = float(number)
                elif value.tag == "Train Metrics Dict/psnr_linear":
                    self.psnr_db = float(number)
        return self


def _show_training_progress(process: subprocess.Popen, run_dir: Path, iterations: int) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    events = TrainingEvents(run_dir)
    columns = (TextColumn("training"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[eta]}"),
               TimeElapsedColumn(), TextColumn("{task.fields[psnr]}"))
    with Progress(*columns, console=CONSOLE) as progress:
        task = progress.add_task("training", total=iterations, eta="", psnr="")
        while process.poll() is None:
            time.sleep(1.0)
            events.update()
            eta = f"{events.eta_s / 60:.1f} min left" if events.eta_s is not None else ""
            psnr = f"PSNR {events.psnr_db:.2f} dB (training rays, linear)" if events.psnr_db is not None else ""
            progress.update(task, completed=min(events.step + 1, iterations), eta=eta, psnr=psnr)


@dataclass
class Demo:
    """Generate, train, evaluate under novel lights, render relit."""

    output_dir: Path = Path("outputs/demo")
    """Everything goes here."""
    scene: SceneName = "pumpkin"
    """Built-in synthetic scene."""
    rig: RigName = DEFAULT_RIG
    """Capture rig (``fluonerf_ns.rigs``): colour display (C, M, Y) or 12-LED light stage."""
    resolution: int = 64
    """Image size in pixels."""
    num_train_views: int = 60
    """Training viewpoints (one primary each, the paper's protocol)."""
    num_test_views: int = 3
    """Held-out viewpoints, each under every test light."""
    method: str = "fluonerf-cpu"
    """nerfstudio method to train (fluonerf-cpu, fluonerf, fluonerf-vanilla)."""
    iterations: int = 2000
    """Training iterations."""
    device: Literal["cpu", "cuda"] = "cpu"
    """Where to train."""
    seed: int = 0
    """Seed of the scene generator."""
    model_options: Dict[str, str] = dataclasses.field(default_factory=dict)
    """Model options for ns-train, name and value (``--model-options specular-start 0.02`` passes
    ``--pipeline.model.specular-start 0.02``)."""

    def train_command(self, data_dir: Path, runs: Path) -> List[str]:
        """The ns-train command line of the demo's run."""
        options = [part for name, value in self.model_options.items() for part in (f"--pipeline.model.{name}", value)]
        return [
            _tool("ns-train"), self.method,
            "--data", str(data_dir),
            "--output-dir", str(runs),
            "--experiment-name", data_dir.name,
            "--timestamp", "demo",
            "--max-num-iterations", str(self.iterations),
            "--steps-per-save", str(self.iterations),
            "--vis", "tensorboard",
            "--machine.device-type", self.device,
            "--viewer.quit-on-train-completion", "True",
            *options,
        ]

    def main(self) -> None:
        from fluonerf_ns.synth.config import SynthConfig
        from fluonerf_ns.synth.generate import generate

        self.output_dir.mkdir(parents=True, exist_ok=True)
        data_dir = self.output_dir / "data" / f"{self.scene}-{self.rig}-{self.resolution}"
        start = self.started = time.perf_counter()
        if not (data_dir / "transforms.json").is_file():
            generate(
                SynthConfig(
                    scene=self.scene,
                    rig=self.rig,
                    output_dir=data_dir,
                    resolution=self.resolution,
                    num_train_views=self.num_train_views,
                    num_test_views=self.num_test_views,
                    seed=self.seed,
                )
            )
        CONSOLE.print(f"data set: {data_dir} ({time.perf_counter() - start:.0f} s)")

        runs = self.output_dir / "runs"
        train_start = time.perf_counter()
        _run(
            self.train_command(data_dir, runs),
            self.output_dir / "train.log",
            run_dir=runs / data_dir.name / self.method / "demo",
            iterations=self.iterations,
        )
        train_seconds = time.perf_counter() - train_start
        config_path = runs / data_dir.name / self.method / "demo" / "config.yml"
        CONSOLE.print(f"trained {self.iterations} iterations in {train_seconds:.0f} s -> {config_path}")

        _run(
            [_tool("ns-eval"), "--load-config", str(config_path), "--output-path", str(self.output_dir / "ns_eval.json")],
            self.output_dir / "eval.log",
        )
        self.evaluate_and_render(config_path, data_dir, train_seconds)

    def evaluate_and_render(self, config_path: Path, data_dir: Path, train_seconds: float) -> None:
        from nerfstudio.utils.eval_utils import eval_setup

        from fluonerf_ns.lights.names import COEFFS_KEY
        from fluonerf_ns.eval.evaluate import evaluate_pipeline, markdown_table, oracle_rows

        _, pipeline, _, _ = eval_setup(config_path, test_mode="test")
        result = evaluate_pipeline(pipeline, data_dir)
        dataset = pipeline.datamanager.eval_dataset
        coeffs = {
            str(Path(f).resolve().relative_to(data_dir.resolve())): dataset.cameras.metadata[COEFFS_KEY][i].double().numpy()
            for i, f in enumerate(dataset.image_filenames)
        }
        oracle = oracle_rows(data_dir, coeffs)
        report = {
            "config": str(config_path),
            "train_seconds": train_seconds,
            "iterations": self.iterations,
            "model_options": self.model_options,
            "fluonerf": result["summary"],
            "oracle": oracle["summary"],
            "per_frame": result["per_frame"],
        }
        (self.output_dir / "per_light_metrics.json").write_text(json.dumps(report, indent=1))
        table = (
            f"## fluonerf ({self.method}{''.join(f', {k} {v}' for k, v in self.model_options.items())}, "
            f"{self.iterations} iterations, {train_seconds:.0f} s)\n\n"
            + markdown_table(result["summary"])
            + "\n\n## oracle (exact primary images, fitted coefficients)\n\n"
            + markdown_table(oracle["summary"])
            + "\n"
        )
        (self.output_dir / "per_light_metrics.md").write_text(table)
        CONSOLE.print(table)
        self.write_record(result["summary"])
        self.render_relit_view(pipeline, data_dir, result)

    def write_record(self, summary: Dict) -> None:
        """``record.json``: the demo's result in the committed-records format (docs/records/demo.json)."""
        import shlex

        from fluonerf_ns.utils.provenance import machine_description, source_commit
        from fluonerf_ns.utils.records import write_record

        overall = summary["all"]
        lights = len([name for name in summary if name != "all"])
        wall_seconds = time.perf_counter() - getattr(self, "started", time.perf_counter())
        record = {
            "kind": "table",
            "section": "Demo",
            "title": f"Demo: {self.scene} on the {self.rig} rig at {self.resolution} px, {self.method}, {self.iterations} iterations",
            "command": shlex.join(["fluonerf-demo", *sys.argv[1:]]),
            "commit": source_commit(),
            "machine": machine_description(self.device),
            "order": 10,
            "columns": ["novel lights", "PSNR dB (8-bit sRGB)", "PSNR dB (linear)", "SSIM", "ΔE00", "wall s", "CPU s"],
            "rows": [[lights, round(overall["psnr"], 2), round(overall["psnr_linear"], 2), round(overall["ssim"], 3),
                      round(overall["delta_e2000"], 2), round(wall_seconds), round(_cpu_seconds())]],
            "notes": "Wall and CPU seconds of the whole command: generation, training and evaluation.",
        }
        write_record(record, self.output_dir / "record.json")

    def render_relit_view(self, pipeline, data_dir: Path, result) -> None:
        import cv2

        from fluonerf_ns.lights.names import COEFFS_KEY
        from fluonerf_ns.eval.relighting_metrics import encode_8bit, load_ground_truth, test_frames
        from fluonerf_ns.lights.compose import compose

        frames = test_frames(data_dir)
        view = frames[0].view_id
        dataset = pipeline.datamanager.eval_dataset
        index_by_file = {str(Path(f).resolve()): i for i, f in enumerate(dataset.image_filenames)}
        rows = []
        stack = None
        for frame in [f for f in frames if f.view_id == view]:
            index = index_by_file[str((data_dir / frame.file_path).resolve())]
            if stack is None:
                stack = pipeline.model.render_primary_images(dataset.cameras[index : index + 1])
            predicted = compose(stack.permute(1, 2, 0, 3), dataset.cameras.metadata[COEFFS_KEY][index]).cpu().numpy()
            gt = load_ground_truth(frame)
            error = np.clip(np.abs(predicted - gt) * 10.0, 0, 1)
            tiles = [encode_8bit(gt), encode_8bit(predicted), encode_8bit(error)]
            row = np.concatenate(tiles, axis=1)
            rows.append((frame.light_name, row))
        zoom = max(1, 192 // rows[0][1].shape[0])
        pictures = []
        for name, row in rows:
            row = cv2.resize((row * 255).astype(np.uint8), None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
            label = np.zeros((row.shape[0], 90, 3), np.uint8)
            cv2.putText(label, name, (4, row.shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
            pictures.append(np.concatenate([label, row], axis=1))
        header = np.zeros((24, pictures[0].shape[1], 3), np.uint8)
        width = rows[0][1].shape[1] // 3 * zoom
        for column, text in enumerate(["ground truth", "fluonerf", "|error| x 10"]):
            cv2.putText(header, text, (90 + column * width + 4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        sheet = np.concatenate([header, *pictures], axis=0)
        path = self.output_dir / "relit_view.png"
        cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
        CONSOLE.print(f"relit held-out view under every test light: {path}")


def entrypoint() -> None:
    tyro.cli(Demo).main()


if __name__ == "__main__":
    entrypoint()
