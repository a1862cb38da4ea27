"""Trace one bench run over its iterations: what the geometry, the brightness and the dyes do.

    python -m tools.training_trace --scene cube-and-ball-display --method fluonerf-structured-cpu --seed 46

Trains one run of a ``fluonerf-bench`` preset exactly as the bench does (same data set, config,
budget, rays and seed: its own random state, so the result is the bench's) and every
``--every`` iterations renders the scene's held-out views and records, beside the loss:

- ``accumulation``: the mean opacity of the views (the generated scenes are closed rooms, so 1
  everywhere; a surface left transparent or turned to fog lowers it);
- ``depth_error``: the median relative error of the rendered depth against the generator's;
- ``brightness``: the rendered primaries' mean over the ground truth's, per primary (1: on scale);
- ``primary_psnr``: the rendered primaries against the generator's, linear, 8-bit sRGB;
- structured heads: each camera channel's gain, the mean rendered dye amounts (all pixels) and the
  mean specular fraction.

Writes ``<output-dir>/<scene>__<method>__seed<seed>.json`` (a compact run record: the trace, the final
evaluation summary and the training time) and, with ``--plot``, a figure of all traces in the folder.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import tyro


@dataclass
class TrainingTrace:
    """Train one bench run and trace its geometry, brightness and dyes over the iterations."""

    scene: str = "cube-and-ball-display"
    """A scene of the preset (e.g. pumpkin-display, pumpkin-lightstage)."""
    method: str = "fluonerf-structured-cpu"
    """A registered method trained on the scene's primaries."""
    seed: int = 42
    """The run's seed (the bench's --seed)."""
    preset: str = "default"
    """The fluonerf-bench preset whose scene, budget and rays are used."""
    iterations: Optional[int] = None
    """Override the preset's budget."""
    stop_at: Optional[int] = None
    """Stop training at this step (the schedule stays the budget's); no final evaluation then."""
    every: int = 50
    """Trace every this many iterations."""
    data_root: Path = Path("outputs/trace/data")
    """Where the scenes are generated (one folder per scene, as the bench's OUTPUT_DIR/data)."""
    output_dir: Path = Path("outputs/trace")
    """Records (and runs) go here."""
    model_options: Tuple[str, ...] = ()
    """Model options as NAME=VALUE (e.g. start-gain=0.3), set as the bench's model options."""
    label: str = ""
    """A name for this variant in the record's file name and the plot (default: the method)."""
    evaluate: bool = True
    """Run the bench's final evaluation (held-out views under the test lights)."""
    threads: int = 1
    """torch threads."""
    checkpoints: Tuple[Path, ...] = ()
    """Only probe these trained runs (their config.yml, e.g. a bench's runs) once and print the figures."""
    plot: Optional[Path] = None
    """Only draw the traces of the records in --output-dir (of --scene; all scenes with --scene all) into this PNG."""

    def main(self) -> None:
        if self.plot is not None:
            plot_traces(sorted(self.output_dir.glob("*__seed*.json")), self.plot, None if self.scene == "all" else self.scene)
            return
        torch.set_num_threads(self.threads)
        if self.checkpoints:
            probe_checkpoints(self.checkpoints, self.data_root)
            return
        record = trace_run(self)
        path = self.output_dir / f"{self.scene}__{self.label or self.method}__seed{self.seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, separators=(",", ":")) + "\n")
        final = record.get("summary", {}).get("all", {})
        print(f"{path}: final PSNR {final.get('psnr', float('nan')):.2f} dB, train {record['train_cpu_s']:.0f} CPU-s")


def _views(data_dir: Path) -> List[str]:
    return sorted(p.name[: -len("_depth.npy")] for p in (data_dir / "ground_truth" / "views").glob("*_depth.npy"))


def _view_camera(pipeline, view: str):
    """The eval camera of ``view`` (its first frame: the primaries need no light)."""
    dataset = pipeline.datamanager.eval_dataset
    names = [Path(f).stem for f in dataset.image_filenames]
    index = next(i for i, n in enumerate(names) if n.startswith(view + "_"))
    return dataset.cameras[index : index + 1].to(pipeline.device)


@torch.no_grad()
def probe(pipeline, data_dir: Path, views: List[str]) -> Dict:
    """The trace's figures at the current step (see the module docstring)."""
    from fluonerf_ns.fields.structured_heads import StructuredRadianceHeads
    from fluonerf_ns.lights.compose import unpack_primary_stack
    from fluonerf_ns.lights.names import DYE_AMOUNTS, PRIMARY_STACK
    from torchmetrics.functional.image import peak_signal_noise_ratio

    from fluonerf_ns.models.lighting import quantise_8bit

    model = pipeline.model
    was_training = model.training
    model.eval()
    scale = float(pipeline.datamanager.train_dataparser_outputs.dataparser_scale)
    accumulation, depth_error, brightness, psnr, dyes = [], [], [], [], []
    for view in views:
        camera = _view_camera(pipeline, view)
        with model.primary_stack():
            outputs = model.field_outputs_for_camera(camera)
        primaries = unpack_primary_stack(outputs[PRIMARY_STACK], model.num_primaries).permute(2, 0, 1, 3).cpu().numpy()
        truth = np.load(data_dir / "ground_truth" / "views" / f"{view}_primaries.npy")  # [C, H, W, 3]
        accumulation.append(float(outputs["accumulation"].mean()))
        gt_depth = np.load(data_dir / "ground_truth" / "views" / f"{view}_depth.npy")
        depth = outputs["depth"].cpu().numpy()[..., 0] / scale
        depth_error.append(float(np.median(np.abs(depth - gt_depth) / gt_depth)))
        brightness.append((primaries.mean((1, 2, 3)) / np.maximum(truth.mean((1, 2, 3)), 1e-12)).tolist())
        # the metrics' 8-bit sRGB of camera RGB (LightingMixin.image_metrics), over all primaries at once
        pred8, gt8 = (quantise_8bit(model.encode_camera(torch.as_tensor(x, dtype=torch.float32))) for x in (primaries, truth))
        psnr.append(float(peak_signal_noise_ratio(pred8, gt8, data_range=1.0)))
        if DYE_AMOUNTS in outputs:
            dyes.append(outputs[DYE_AMOUNTS].reshape(-1, outputs[DYE_AMOUNTS].shape[-1]).mean(0).tolist())
    point: Dict = {
        "accumulation": float(np.mean(accumulation)),
        "depth_error": float(np.mean(depth_error)),
        "brightness": np.mean(brightness, axis=0).tolist(),
        "primary_psnr": float(np.mean(psnr)),
    }
    heads = [m for m in model.modules() if isinstance(m, StructuredRadianceHeads)]
    if heads:
        point["gain"] = torch.exp(heads[-1].log_gain).tolist()
    if dyes:
        point["dye_amounts"] = np.mean(dyes, axis=0).tolist()
    if hasattr(model, "active_dye_count"):
        point["active_dyes"] = model.active_dye_count()
    model.train(was_training)
    return point


def probe_checkpoints(configs: Tuple[Path, ...], data_root: Path) -> None:
    """The probe's figures of each trained run (``config.yml``) on its scene's held-out views."""
    import contextlib
    import io

    from nerfstudio.utils.eval_utils import eval_setup

    for config_path in configs:
        with contextlib.redirect_stdout(io.StringIO()):
            config, pipeline, _, _ = eval_setup(config_path, test_mode="test")
        data = Path(config.pipeline.datamanager.data)
        data_dir = data.parent if data.suffix == ".json" else data
        point = probe(pipeline, data_dir, _views(data_dir))
        print(f"{config_path}: acc {point['accumulation']:.3f} depth err {point['depth_error']:.3f} "
              f"PSNR {point['primary_psnr']:.2f}" + (f" dyes {np.round(point.get('dye_amounts', []), 4).tolist()} active {point['active_dyes']}" if "active_dyes" in point else ""))


def trace_run(options: TrainingTrace) -> Dict:
    from fluonerf_ns.bench import evaluation
    from fluonerf_ns.bench.presets import TRANSFORMS, get_preset
    from fluonerf_ns.bench.runner import TrainingRun, own_random_state, prepare_config
    from fluonerf_ns.bench.worker import ensure_scene
    from fluonerf_ns.method_configs.baseline_configs import ALL_CONFIGS

    preset = get_preset(options.preset)
    spec = preset.scene(options.scene)
    run_spec = next((r for r in preset.runs if r.scene == options.scene and r.method == options.method), None)
    training_set = run_spec.training_set if run_spec else "primaries"
    iterations = options.iterations or (run_spec.iterations if run_spec else 2000)
    data_dir = options.data_root / options.scene
    ensure_scene(spec, data_dir)
    model_options = tuple(tuple(o.split("=", 1)) for o in options.model_options) + tuple(preset.model_options)
    label = options.label or options.method
    config = prepare_config(
        ALL_CONFIGS[options.method], data_dir / TRANSFORMS[training_set], options.output_dir / "runs",
        options.scene, f"{label}-seed{options.seed}", iterations, preset.rays_per_batch, seed=options.seed,
        model_options=model_options,  # type: ignore[arg-type]
    )
    run = TrainingRun(label, config)
    views = _views(data_dir)
    trace: List[Dict] = []
    started = time.perf_counter()
    while True:
        with own_random_state(run):  # the probe draws nothing from the run's stream
            point = probe(run.pipeline, data_dir, views)
        point.update(step=run.step, loss=run.losses[-1] if run.losses else None)
        trace.append(point)
        print(f"[{time.perf_counter() - started:5.0f} s] step {run.step}: acc {point['accumulation']:.3f} "
              f"depth err {point['depth_error']:.3f} bright {np.round(point['brightness'], 2).tolist()[:4]} "
              f"PSNR {point['primary_psnr']:.2f}" + (f" gain {np.round(point['gain'], 2).tolist()}" if "gain" in point else "")
              + (f" dyes {np.round(point['dye_amounts'], 3).tolist()}" if "dye_amounts" in point else ""), flush=True)
        if run.done or (options.stop_at is not None and run.step >= options.stop_at):
            break
        run.train(options.every)
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    record: Dict = {
        "commit": commit, "scene": options.scene, "method": options.method, "label": label, "seed": options.seed,
        "model_options": [list(o) for o in model_options], "iterations": iterations,
        "rays_per_batch": preset.rays_per_batch, "train_wall_s": run.train_wall_s, "train_cpu_s": run.train_cpu_s,
        "trace": trace,
    }
    if options.evaluate and run.done:
        with own_random_state(run):
            evaluated = evaluation.evaluate_run(run.pipeline, data_dir)
        record["summary"] = evaluated["summary"]
        record.update({k: v for k, v in evaluated.items() if k.startswith("summary_")})
    return record


_PANELS = (
    ("accumulation", "mean opacity", lambda p: p["accumulation"], "linear"),
    ("depth_error", "depth error (median, relative)", lambda p: p["depth_error"], "log"),
    ("brightness", "brightness (rendered / true)", lambda p: float(np.mean(p["brightness"])), "log"),
    ("primary_psnr", "primaries PSNR (dB)", lambda p: p["primary_psnr"], "linear"),
    ("gain", "gain (mean of channels)", lambda p: float(np.mean(p["gain"])) if "gain" in p else None, "log"),
    ("dye_amounts", "rendered dye amounts (sum)", lambda p: float(np.sum(p["dye_amounts"])) if "dye_amounts" in p else None, "log"),
)


def plot_traces(paths: List[Path], output: Path, scene: Optional[str]) -> None:
    """One panel per traced figure over the iterations, a line per record (label, seed and final PSNR)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [json.loads(p.read_text()) for p in paths]
    records = [r for r in records if scene is None or r["scene"] == scene]
    if not records:
        raise SystemExit(f"no trace records{f' of {scene}' if scene else ''} among {len(paths)} files")
    figure, axes = plt.subplots(2, 3, figsize=(15, 7.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, record in enumerate(records):
        final = record.get("summary", {}).get("all", {}).get("psnr")
        name = f"{record['scene']} {record['label']} @{record['seed']}" + (f" ({final:.2f} dB)" if final else "")
        steps = [p["step"] for p in record["trace"]]
        for axis, (_, title, value, scale) in zip(axes.flat, _PANELS):
            values = [value(p) for p in record["trace"]]
            if any(v is None for v in values):
                continue
            axis.plot(steps, values, label=name, color=colours[index % len(colours)])
            axis.set_title(title)
            axis.set_yscale(scale)
            axis.set_xlabel("iteration")
    axes.flat[0].legend(fontsize=7)
    figure.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(output, dpi=90)
    print(f"{output}: {len(records)} traces")


if __name__ == "__main__":
    tyro.cli(TrainingTrace).main()
