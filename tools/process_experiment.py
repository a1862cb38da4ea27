"""End-to-end check of ``fluonerf-process`` on a generated scene (run once, not a CI test).

    python -m tools.process_experiment --work /tmp/process-experiment --iterations 1500

1. ``fluonerf-synth`` renders a display data set at 256 × 256 (exact poses and lights);
2. reference images under C, M, Y (and W) from a fixed viewpoint, and a patch box on the floor;
3. ``fluonerf-process display`` on the generator's images only: SfM poses, calibrated lights
   (test frames too: their lights are display colours, calibrated like any frame);
4. ``fluonerf-process compare``: rotation/position errors after a similarity alignment, light errors;
5. both data sets downscaled (×4 by default, 64 × 64) in linear light;
6. ``ns-train fluonerf-cpu`` on each with the same budget, once per seed (``--seeds``): at CPU
   budgets one seed against another moves PSNR by up to ~2 dB, more than the poses do;
7. per-light PSNR on the test frames (novel views under novel lights) for both, per seed and the
   mean over seeds.

Every step is skipped when its output exists, so a run can be resumed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import List


def _tool(name: str) -> str:
    candidate = Path(sys.executable).with_name(name)
    return str(candidate) if candidate.exists() else name


def _run(command: List[str], log: Path, timeout: float = 7200) -> None:
    print("$ " + " ".join(command), flush=True)
    with open(log, "w") as handle:
        result = subprocess.run(command, stdout=handle, stderr=subprocess.STDOUT, timeout=timeout, env=dict(os.environ, CUDA_VISIBLE_DEVICES=""))
    if result.returncode != 0:
        raise SystemExit(f"failed ({result.returncode}): {' '.join(command)}\n{log.read_text()[-3000:]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--scene", default="cube-and-ball")
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--num-train-views", type=int, default=40)
    parser.add_argument("--num-test-views", type=int, default=4)
    parser.add_argument("--downscale", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=1500)
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--seeds", type=int, nargs="+", default=[42, 7, 1, 2], help="one training run per seed and data set")
    parser.add_argument("--center-method", default="focus", choices=["poses", "focus", "none"],
                        help="fluonerf-data --center-method for both data sets (focus: the point the cameras look at)")
    parser.add_argument("--rgb-loss-space", default="srgb", choices=["srgb", "linear"], help="the model's rgb_loss_space")
    parser.add_argument("--synth", type=Path, default=None, help="an existing fluonerf-synth display data set")
    args = parser.parse_args()
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    timings = {}

    synth = args.synth.resolve() if args.synth else work / "synth"
    if not (synth / "transforms.json").is_file():
        started = time.perf_counter()
        _run([_tool("fluonerf-synth"), "--scene", args.scene, "--rig", "display", "--resolution", str(args.resolution),
              "--num-train-views", str(args.num_train_views), "--num-test-views", str(args.num_test_views),
              "--output-dir", str(synth), "--no-progress"], work / "synth.log")
        timings["synth_s"] = time.perf_counter() - started

    references = work / "references"
    if not (references / "references.json").is_file():
        from tests.helpers.synthetic_capture import render_references

        render_references(synth, references)
    info = json.loads((references / "references.json").read_text())

    processed = work / "processed"
    if not (processed / "transforms.json").is_file():
        meta = json.loads((synth / "transforms.json").read_text())
        val = [Path(p).name for p in meta["val_filenames"]]
        started = time.perf_counter()
        _run([_tool("fluonerf-process"), "display", "--images", str(synth / "images"),
              "--references", *info["references"], "--reference-white", info["reference_white"],
              "--patch-box", *[str(v) for v in info["patch_box"]],
              "--test-frames", "test_*", "--val-frames", *val,
              "--primary-spectra", str(synth / "spectra" / "primaries.csv"),
              "--output-dir", str(processed), "--overwrite"], work / "process.log")
        timings["process_s"] = time.perf_counter() - started

    from fluonerf_ns.process.tools import compare_datasets

    comparison = compare_datasets(processed, synth)
    (work / "compare.json").write_text(json.dumps(comparison, indent=2))
    report = json.loads((processed / "process_report.json").read_text())

    small = {}
    for name, source in (("generator", synth), ("processed", processed)):
        target = work / f"{name}_{args.downscale}x"
        if not (target / "transforms.json").is_file():
            from fluonerf_ns.process.tools import DownscaleConfig, downscale_dataset

            downscale_dataset(DownscaleConfig(data=source, factor=args.downscale, output_dir=target, overwrite=True))
        small[name] = target

    results = {name: {} for name in small}
    for seed in args.seeds:
        runs = work / f"runs_seed{seed}"
        for name, data in small.items():
            config_path = runs / name / "fluonerf-cpu" / "exp" / "config.yml"
            if not config_path.is_file():
                started = time.perf_counter()
                _run([_tool("ns-train"), "fluonerf-cpu", "--data", str(data), "--output-dir", str(runs), "--experiment-name", name,
                      "--timestamp", "exp", "--max-num-iterations", str(args.iterations), "--steps-per-save", str(args.iterations),
                      "--vis", "tensorboard", "--machine.device-type", "cpu", "--machine.seed", str(seed),
                      "--pipeline.datamanager.train-num-rays-per-batch", str(args.rays),
                      "--pipeline.model.rgb-loss-space", args.rgb_loss_space,
                      "--viewer.quit-on-train-completion", "True", "fluonerf-data", "--center-method", args.center_method],
                     work / f"train_seed{seed}_{name}.log")
                timings[f"train_seed{seed}_{name}_s"] = time.perf_counter() - started
            from nerfstudio.utils.eval_utils import eval_setup

            from fluonerf_ns.eval.evaluate import evaluate_pipeline

            _, pipeline, _, _ = eval_setup(config_path, test_mode="test")
            results[name][seed] = evaluate_pipeline(pipeline, data, progress=False)["summary"]["all"]

    def _mean(name: str, key: str) -> float:
        return float(sum(results[name][seed][key] for seed in args.seeds) / len(args.seeds))

    summary = {
        "registered": f"{report['sfm']['registered']} of {report['sfm']['images']}",
        "poses": {k: comparison["poses"][k] for k in ("rotation_error_deg", "position_error_relative", "scene_size")},
        "coefficients": comparison["coefficients"]["relative_error"],
        "calibration_residual": report["calibration"]["residual"],
        "psnr_generator": _mean("generator", "psnr"),
        "psnr_processed": _mean("processed", "psnr"),
        "psnr_linear_generator": _mean("generator", "psnr_linear"),
        "psnr_linear_processed": _mean("processed", "psnr_linear"),
        "ssim_generator": _mean("generator", "ssim"),
        "ssim_processed": _mean("processed", "ssim"),
        "psnr_per_seed": {name: {seed: results[name][seed]["psnr"] for seed in args.seeds} for name in results},
        "seeds": args.seeds,
        "center_method": args.center_method,
        "rgb_loss_space": args.rgb_loss_space,
        "iterations": args.iterations,
        "downscale": args.downscale,
        "timings": timings,
        "per_seed": results,
    }
    (work / "results.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "per_seed"}, indent=2))


if __name__ == "__main__":
    main()
