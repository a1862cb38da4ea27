"""fluonerf-bench: run methods on generated scenes at fixed iteration budgets and test the paper's findings.

    fluonerf-bench --preset quick --output-dir outputs/bench-quick      # ~10 min on 2 CPU cores
    fluonerf-bench --preset default --output-dir outputs/bench           # ~45 min on 2 CPU cores
    fluonerf-bench --preset gpu --output-dir outputs/bench-gpu           # one GPU
    fluonerf-bench --preset quick --methods fluonerf-cpu fluonerf-wnerf-cpu --scenes pumpkin-display
    fluonerf-bench --report-only --output-dir outputs/bench-quick        # redo tables and figures

Every run is evaluated at fractions of its budget (all metrics, per test light, masked to
fluorescent pixels and depth edges), giving error-versus-time curves; beside them, reference
rows: the oracle (exact primary images composed with each light's response or spectral fit)
and W-NeRF's white-balance ceiling, and each light's fit residuals. See docs/benchmark.md.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Literal, Optional, Tuple

import tyro

from fluonerf_ns.bench.presets import PRESETS, Preset, RunSpec, backbone_of, get_preset

# relative cost of one iteration, for sharing scenes between workers
_COST = {"vanilla": 50.0}


@dataclass
class Bench:
    """Benchmark fluonerf against W-NeRF and RGB-NeRF on generated scenes (error versus time)."""

    preset: Literal["quick", "default", "gpu", "paper"] = "quick"
    """Scenes, methods and budgets (see fluonerf_ns/bench/presets.py and docs/benchmark.md)."""
    output_dir: Path = Path("outputs/bench")
    """Data sets, runs, tables and figures go here."""
    methods: Optional[Tuple[str, ...]] = None
    """Keep only runs of these methods or run names (e.g. fluonerf-cpu fluonerf-wnerf-cpu fluonerf-cpu@3)."""
    scenes: Optional[Tuple[str, ...]] = None
    """Keep only these scenes (e.g. pumpkin-display woodwork-display pumpkin-lightstage)."""
    iterations: Optional[int] = None
    """Override the budget of every non-vanilla run."""
    vanilla_iterations: Optional[int] = None
    """Override the budget of the vanilla (paper's network) runs."""
    rays_per_batch: Optional[int] = None
    """Override the training rays per batch (the same for every run)."""
    eval_fractions: Optional[Tuple[float, ...]] = None
    """Override the fractions of each budget at which every run is evaluated."""
    resolution: Optional[int] = None
    """Override the image size of every scene."""
    train_views: Optional[int] = None
    """Override the number of training images of every scene."""
    test_views: Optional[int] = None
    """Override the number of held-out views of every scene (each under every test light)."""
    workers: Optional[int] = None
    """Processes, each owning whole scenes (default: 2 on CPU, 1 on CUDA)."""
    threads: Optional[int] = None
    """torch threads per worker (default: the preset's; 1 on CPU, which is fastest on a shared machine)."""
    device: Optional[Literal["cpu", "cuda"]] = None
    """Override the preset's device."""
    seed: int = 42
    """Seed of every run's initialisation."""
    regenerate: bool = False
    """Re-render the scenes even when the output folder has them."""
    plots: bool = True
    """Write the PNG figures."""
    report_only: bool = False
    """Only rebuild tables and figures from OUTPUT_DIR/results.json."""

    def build_preset(self) -> Preset:
        preset = get_preset(self.preset)
        runs: List[RunSpec] = []
        for run in preset.runs:
            if self.methods and run.method not in self.methods and run.name not in self.methods:
                continue
            if self.scenes and run.scene not in self.scenes:
                continue
            vanilla = backbone_of(run.method) == "vanilla"
            if vanilla and self.vanilla_iterations:
                run = dataclasses.replace(run, iterations=self.vanilla_iterations)
            elif not vanilla and self.iterations:
                run = dataclasses.replace(run, iterations=self.iterations)
            runs.append(run)
        if not runs:
            raise SystemExit("fluonerf-bench: no run left after --methods / --scenes")
        used = {r.scene for r in runs}
        scenes = [s for s in preset.scenes if s.key in used]
        for name, value in (("resolution", self.resolution), ("num_train_views", self.train_views), ("num_test_views", self.test_views)):
            if value:
                scenes = [dataclasses.replace(s, **{name: value}) for s in scenes]
        return dataclasses.replace(
            preset,
            scenes=scenes,
            runs=runs,
            rays_per_batch=self.rays_per_batch or preset.rays_per_batch,
            eval_fractions=tuple(self.eval_fractions) if self.eval_fractions else preset.eval_fractions,
            threads=self.threads if self.threads is not None else preset.threads,
            device=self.device or preset.device,
        )

    def main(self) -> None:
        from fluonerf_ns.bench.report import write_report

        out = self.output_dir
        if self.report_only:
            results = json.loads((out / "results.json").read_text())
            summary = write_report(results, out, self.plots)
            _print_findings(summary["findings"], out)
            return
        started = time.perf_counter()
        preset = self.build_preset()
        workers = self.workers or (1 if preset.device == "cuda" else 2)
        groups = assign_groups(preset, workers)
        out.mkdir(parents=True, exist_ok=True)
        (out / "work").mkdir(exist_ok=True)
        from fluonerf_ns.bench.worker import preset_to_json

        plan = {"preset": preset_to_json(preset), "groups": groups, "output_dir": str(out.resolve()), "regenerate": self.regenerate, "seed": self.seed}
        plan_path = out / "work" / "plan.json"
        plan_path.write_text(json.dumps(plan, indent=1))
        load_start = _load()
        print(f"fluonerf-bench {preset.name}: {len(preset.runs)} runs on {len(preset.scenes)} scenes, {len(groups)} worker(s): "
              + "; ".join(", ".join(g) for g in groups) + f" (progress: {out}/work/worker_*.log)", flush=True)
        run_workers(plan_path, len(groups), out)
        merged: Dict = {"scenes": {}, "runs": {}, "references": {}, "generation": {}}
        for index in range(len(groups)):
            part = json.loads((out / "work" / f"group_{index}.json").read_text())
            for key in merged:
                merged[key].update(part.get(key, {}))
        # keep the preset's order of scenes and runs
        merged["scenes"] = {s.key: merged["scenes"][s.key] for s in preset.scenes if s.key in merged["scenes"]}
        merged["runs"] = {r.key: merged["runs"][r.key] for r in preset.runs if r.key in merged["runs"]}
        merged["meta"] = {
            "preset": preset.name,
            "description": preset.description,
            "workers": len(groups),
            "threads": preset.threads,
            "device": preset.device,
            "rays_per_batch": preset.rays_per_batch,
            "eval_fractions": list(preset.eval_fractions),
            "total_wall_s": time.perf_counter() - started,
            "load_average_start": load_start,
            "load_average_end": _load(),
            "cpu_count": os.cpu_count(),
            "command": " ".join(sys.argv),
        }
        summary = write_report(merged, out, self.plots)
        merged["meta"]["total_wall_s"] = time.perf_counter() - started
        (out / "results.json").write_text(json.dumps(merged, indent=1, default=str))
        print(f"fluonerf-bench {preset.name}: done in {merged['meta']['total_wall_s'] / 60:.1f} min", flush=True)
        _print_findings(summary["findings"], out)


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover
        return "?"


def _print_findings(findings, out: Path) -> None:
    for f in findings:
        print(f"({f['finding']}) {f['claim']}: {f['verdict'].upper()} - {f['summary']}", flush=True)
    print(f"tables and figures: {out}/report.md, results.json, curves.csv, per_light.csv, bench_*.png", flush=True)


def assign_groups(preset: Preset, workers: int) -> List[List[str]]:
    """Share whole scenes among workers, balancing the estimated training cost (greedy)."""
    cost: Dict[str, float] = {s.key: 0.0 for s in preset.scenes}
    for run in preset.runs:
        factor = _COST.get(backbone_of(run.method), 1.0) * (1.6 if "rgbnerf" in run.method else 1.0)
        cost[run.scene] += run.iterations * factor
    groups: List[List[str]] = [[] for _ in range(max(1, min(workers, len(cost))))]
    loads = [0.0] * len(groups)
    for key in sorted(cost, key=lambda k: -cost[k]):
        index = loads.index(min(loads))
        groups[index].append(key)
        loads[index] += cost[key]
    order = [s.key for s in preset.scenes]
    return [sorted(g, key=order.index) for g in groups if g]


def run_workers(plan_path: Path, count: int, out: Path) -> None:
    """Start the workers (python -m fluonerf_ns.bench.worker) and wait; fail with a log's tail."""
    env = dict(os.environ)
    processes = []
    for index in range(count):
        log = open(out / "work" / f"worker_{index}.log", "w")
        command = [sys.executable, "-m", "fluonerf_ns.bench.worker", str(plan_path), str(index)]
        processes.append((subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env), log, index))
    failed = []
    for process, log, index in processes:
        process.wait()
        log.close()
        if process.returncode != 0:
            failed.append(index)
    if failed:
        tails = "\n".join(f"--- worker {i} ---\n" + (out / "work" / f"worker_{i}.log").read_text()[-3000:] for i in failed)
        raise SystemExit(f"fluonerf-bench: worker(s) {failed} failed\n{tails}")


def entrypoint() -> None:
    tyro.cli(Bench).main()


if __name__ == "__main__":
    entrypoint()
