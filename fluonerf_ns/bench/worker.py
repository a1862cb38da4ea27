"""One bench worker: generate its scenes, train its runs interleaved, evaluate, compute references.

    python -m fluonerf_ns.bench.worker <plan.json> <group index>

The plan (written by ``fluonerf-bench``) lists the preset and which scenes each worker owns; a
worker owns whole scenes, so the runs compared with each other (fluonerf-cpu and
fluonerf-vanilla of one scene, say) share one process and are interleaved slice by slice.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import traceback
from pathlib import Path
from typing import Dict, List

import numpy as np
import torch

from fluonerf_ns.bench import evaluation
from fluonerf_ns.bench.presets import TRANSFORMS, Preset, RunSpec, SceneSpec, backbone_of, method_family
from fluonerf_ns.bench.runner import TrainingRun, prepare_config


def preset_from_json(data: Dict) -> Preset:
    data = dict(data)
    data["scenes"] = [
        SceneSpec(**{**s, "led_peaks_nm": tuple(s["led_peaks_nm"]) if s.get("led_peaks_nm") else None, "extra_test_lights": tuple(s.get("extra_test_lights", ()))})
        for s in data["scenes"]
    ]
    data["runs"] = [RunSpec(**r) for r in data["runs"]]
    data["eval_fractions"] = tuple(data["eval_fractions"])
    return Preset(**data)


def preset_to_json(preset: Preset) -> Dict:
    return dataclasses.asdict(preset)


def synth_config(spec: SceneSpec, output_dir: Path):
    from fluonerf_ns.synth.config import SynthConfig

    return SynthConfig(
        scene=spec.scene,  # type: ignore[arg-type]
        rig=spec.rig,  # type: ignore[arg-type]
        output_dir=output_dir,
        resolution=spec.resolution,
        num_train_views=spec.num_train_views,
        num_test_views=spec.num_test_views,
        seed=spec.seed,
        led_peaks_nm=spec.led_peaks_nm,
        samples_per_side=spec.samples_per_side,
        extra_test_lights=tuple(spec.extra_test_lights),
        baselines=True,
        progress=False,
        overwrite=True,
    )


def ensure_scene(spec: SceneSpec, output_dir: Path, regenerate: bool = False) -> Dict:
    """Generate the scene unless a folder made with the same settings is there. Returns timing info."""
    from fluonerf_ns.synth.generate import generate

    config = synth_config(spec, output_dir)
    scene_file = output_dir / "scene.json"
    wanted = {k: v for k, v in config.to_json().items() if k not in ("overwrite", "progress", "output_dir")}
    if scene_file.is_file() and not regenerate:
        existing = json.loads(scene_file.read_text()).get("config", {})
        if all(existing.get(k) == v for k, v in wanted.items()) and (output_dir / "transforms_rgbnerf.json").is_file():
            return {"generated": False, "seconds": 0.0}
    started = time.perf_counter()
    generate(config)
    return {"generated": True, "seconds": time.perf_counter() - started}


def _fractions(preset: Preset) -> List[float]:
    grid = {round(s / preset.slices, 6) for s in range(1, preset.slices + 1)}
    return sorted(grid | {round(f, 6) for f in preset.eval_fractions})


def _log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def run_group(preset: Preset, scene_keys: List[str], output_dir: Path, regenerate: bool = False, seed: int = 42) -> Dict:
    """Everything of the scenes ``scene_keys``: returns the group's results (see ``findings``)."""
    if preset.threads:
        torch.set_num_threads(preset.threads)
    output_dir = Path(output_dir)
    device = preset.device
    if device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("fluonerf-bench: this preset trains on CUDA and no GPU is visible (use --device cpu)")
    results: Dict = {"scenes": {}, "runs": {}, "references": {}, "generation": {}}
    for key in scene_keys:
        spec = preset.scene(key)
        _log(f"scene {key}: generating")
        results["generation"][key] = ensure_scene(spec, output_dir / "data" / key, regenerate)
        results["scenes"][key] = dataclasses.asdict(spec)

    specs = [r for r in preset.runs if r.scene in scene_keys]
    runs: Dict[str, TrainingRun] = {}
    for spec in specs:
        from fluonerf_ns.method_configs.baseline_configs import ALL_CONFIGS

        data_dir = output_dir / "data" / spec.scene
        config = prepare_config(
            ALL_CONFIGS[spec.method],
            data_dir / TRANSFORMS[spec.training_set],
            output_dir / "runs",
            spec.scene,
            spec.name,
            spec.iterations,
            preset.rays_per_batch,
            device=device,
            seed=seed,
        )
        runs[spec.key] = TrainingRun(spec.key, config)
        results["runs"][spec.key] = {
            "scene": spec.scene,
            "name": spec.name,
            "method": spec.method,
            "family": method_family(spec.method),
            "backbone": backbone_of(spec.method),
            "training_set": spec.training_set,
            "iterations": spec.iterations,
            "rays_per_batch": preset.rays_per_batch,
            "config": str(config.get_base_dir() / "config.yml"),
            "setup_wall_s": runs[spec.key].setup_wall_s,
            "curve": [],
        }
        _log(f"run {spec.key}: {spec.method} on {TRANSFORMS[spec.training_set]}, {spec.iterations} iterations")

    keep = {key: evaluation.keep_view(output_dir / "data" / key) for key in scene_keys}
    eval_fractions = {round(f, 6) for f in preset.eval_fractions}
    for fraction in _fractions(preset):
        for spec in specs:  # interleaved: every run advances to the same fraction of its budget in turn
            run = runs[spec.key]
            run.train(int(round(fraction * run.budget)) - run.step)
        if fraction not in eval_fractions:
            continue
        for spec in specs:
            run = runs[spec.key]
            started = time.perf_counter()
            last = fraction == max(eval_fractions)
            evaluated = evaluation.evaluate_run(run.pipeline, output_dir / "data" / spec.scene, keep_views=[keep[spec.scene]] if last else [])
            point = dict(run.timing(), fraction=fraction, eval_wall_s=time.perf_counter() - started, summary=evaluated["summary"])
            point.update({k: v for k, v in evaluated.items() if k.startswith("summary_")})
            results["runs"][spec.key]["curve"].append(point)
            if last:
                results["runs"][spec.key]["per_frame"] = evaluated["per_frame"]
                _save_predictions(output_dir, spec, evaluated["predictions"])
            _log(
                f"{spec.key} step {run.step}: PSNR {evaluated['summary']['all']['psnr']:.2f} dB, "
                f"train {run.train_wall_s:.0f} s wall / {run.train_cpu_s:.0f} s CPU"
            )
    for spec in specs:
        results["runs"][spec.key]["checkpoint_config"] = str(runs[spec.key].save())

    for key in scene_keys:
        _log(f"scene {key}: references")
        results["references"][key] = references(output_dir / "data" / key)
    return results


def _save_predictions(output_dir: Path, spec: RunSpec, predictions) -> None:
    folder = output_dir / "predictions"
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {f"{view}|{light}": image for (view, light), image in predictions.items()}
    np.savez_compressed(folder / f"{spec.scene}__{spec.name}.npz", **arrays)


def references(data_dir: Path) -> Dict:
    """Oracles (response and spectral fits) for each training set's primaries, W-NeRF's white-balance
    ceiling, and every test light's fit residuals."""
    out: Dict = {"fits": {}, "lights": list(evaluation.test_light_spectra(data_dir))}
    for key, name in (("primaries", "transforms.json"), ("rgb", "transforms_rgbnerf.json")):
        if not (data_dir / name).is_file():
            continue
        out["fits"][key] = {}
        for metric in ("response", "spectral", "nonnegative_coefficients"):
            result = evaluation.oracle(data_dir, name, metric)
            out[f"oracle_{key}_{metric}"] = result["summary"]
            out["fits"][key][metric] = result["fits"]
    if (data_dir / "transforms_wnerf.json").is_file():
        out["oracle_white_balance"] = evaluation.white_balance_oracle(data_dir)["summary"]
    return out


def main(argv: List[str]) -> int:
    plan_path, group = Path(argv[0]), int(argv[1])
    plan = json.loads(plan_path.read_text())
    preset = preset_from_json(plan["preset"])
    output_dir = Path(plan["output_dir"])
    scene_keys = plan["groups"][group]
    out_path = output_dir / "work" / f"group_{group}.json"
    try:
        results = run_group(preset, scene_keys, output_dir, plan.get("regenerate", False), plan.get("seed", 42))
    except Exception:  # noqa: BLE001 - reported to the parent through the log and exit status
        traceback.print_exc()
        return 1
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, default=_json_default))
    _log(f"wrote {out_path}")
    return 0


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value)}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
