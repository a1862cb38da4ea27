"""fluonerf-bench: run methods on generated scenes at fixed iteration budgets and test the paper's findings.

    fluonerf-bench --preset quick --output-dir outputs/bench-quick      # minutes on 2 CPU cores (docs/results.md)
    fluonerf-bench --preset default --output-dir outputs/bench           # about an hour per seed on 2 CPU cores
    fluonerf-bench --preset default --seeds 3 --output-dir outputs/bench # mean ± spread of 3 seeds
    fluonerf-bench --preset gpu --output-dir outputs/bench-gpu           # one GPU
    fluonerf-bench --preset quick --methods fluonerf-cpu fluonerf-wnerf-cpu --scenes pumpkin-display
    fluonerf-bench --report-only --output-dir outputs/bench-quick        # redo tables and figures
    fluonerf-bench --preset default --seeds 3 --collect-only --output-dir outputs/bench  # report the stored runs, train nothing
    fluonerf-bench --preset default --output-dir outputs/bench --resume  # after a kill: train only what is missing
    fluonerf-bench --preset gpu --ray-address ray://head:10001 ...      # on an existing Ray cluster

The runs are Ray tasks, one per scene and seed (its runs interleaved in one process;
fluonerf_ns/bench/scheduler.py), on a local Ray runtime unless --ray-address or RAY_ADDRESS names a
cluster. With --seeds N every run is trained at seeds SEED .. SEED+N-1; tables and figures give the
mean ± half the range, and findings count a gap only beyond it (fluonerf_ns/bench/seeds.py).

Every run is evaluated at fractions of its budget (all metrics, per test light, masked to
fluorescent pixels and depth edges), giving error-versus-time curves; beside them, reference
rows: the oracle (exact primary images composed with each light's response or spectral fit)
and W-NeRF's white-balance ceiling, and each light's fit residuals. See docs/benchmark.md.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Literal, Optional, Tuple

import tyro

from fluonerf_ns.bench.presets import Preset, RunSpec, backbone_of, get_preset


@dataclass
class Bench:
    """Benchmark fluonerf against W-NeRF and RGB-NeRF on generated scenes (error versus time)."""

    preset: Literal["quick", "default", "gpu", "paper", "heads"] = "quick"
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
    """CPUs of the local Ray runtime, i.e. scenes trained at once, each in its own process
    (default: 2 on CPU, 1 on CUDA); a cluster's own resources decide there."""
    ray_address: Optional[str] = None
    """An existing Ray cluster to run on (e.g. ray://head:10001 or auto; default: $RAY_ADDRESS, else a
    local runtime). Its nodes need this package installed and OUTPUT_DIR at the same path."""
    resume: bool = False
    """Keep the runs already stored in OUTPUT_DIR (made with the same settings) and train only the others."""
    threads: Optional[int] = None
    """torch threads per worker (default: the preset's; 1 on CPU, which is fastest on a shared machine)."""
    device: Optional[Literal["cpu", "cuda"]] = None
    """Override the preset's device."""
    seed: int = 42
    """Seed of every run's initialisation (the first seed with --seeds)."""
    seeds: int = 1
    """Train every run at this many seeds (SEED, SEED+1, ...); the report gives the mean ± half range."""
    regenerate: bool = False
    """Re-render the scenes even when the output folder has them."""
    plots: bool = True
    """Write the PNG figures."""
    report_only: bool = False
    """Only rebuild tables and figures from OUTPUT_DIR/results.json."""
    collect_only: bool = False
    """Train nothing: merge the stored records of the selection (every seed of --seeds) into results.json,
    the tables and the figures (runs without a record are left out)."""
    model_options: Dict[str, str] = dataclasses.field(default_factory=dict)
    """Model options, name and value, for every selected run (``--model-options specular-start 0.2`` sets
    pipeline.model.specular_start): an ablation without a new method. Records are told apart by their
    model digest, so use another --output-dir or --resume retrains; runs whose model lacks an option are refused."""
    rescore: bool = False
    """Train nothing: add to every stored run of the selection the evaluation rows it lacks (rows the
    evaluation gained since it was trained, e.g. structured heads' direct spectrum renders), from its
    final checkpoint, then rebuild the report."""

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
        options = tuple(self.model_options.items())
        if options:
            from fluonerf_ns.bench.runner import with_model_options
            from fluonerf_ns.method_configs.baseline_configs import ALL_CONFIGS

            for method in sorted({r.method for r in runs}):
                try:
                    with_model_options(ALL_CONFIGS[method].pipeline.model, options)
                except ValueError as error:
                    raise SystemExit(f"fluonerf-bench: --model-options for {method}: {error} (choose runs with --methods)") from None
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
            model_options=options,
        )

    def main(self) -> None:
        from fluonerf_ns.bench.report import write_report

        out = self.output_dir
        if self.seeds < 1:
            raise SystemExit(f"fluonerf-bench: --seeds {self.seeds}: must be at least 1")
        seeds = [self.seed + i for i in range(self.seeds)]
        if self.report_only:
            results = json.loads((out / "results.json").read_text())
            summary = write_report(results, out, self.plots)
            _write_record(results, out)
            _print_findings(summary["findings"], out)
            return
        started = time.perf_counter()
        preset = self.build_preset()
        workers = self.workers or (1 if preset.device == "cuda" else 2)
        from fluonerf_ns.bench import scheduler

        out.mkdir(parents=True, exist_ok=True)
        (out / "work").mkdir(exist_ok=True)
        train = not (self.rescore or self.collect_only)
        if not train and self.regenerate:
            raise SystemExit("fluonerf-bench: --rescore and --collect-only read the stored runs of the data sets they were trained on; drop --regenerate")
        if not self.resume and train:
            scheduler.clear_records(out)
        if self.regenerate:  # here, once: every seed's task of a scene then generates it under one lock
            for spec in preset.scenes:
                shutil.rmtree(out / "data" / spec.key, ignore_errors=True)
        (out / "work" / "plan.json").write_text(json.dumps(scheduler.plan_json(preset, out, self.regenerate, seeds), indent=1))
        if self.rescore:
            self._rescore(preset, out, seeds)
        work = scheduler.missing_work(preset, out, seeds) if train else {}
        todo = sum(len(runs) for runs, _ in work.values())
        total = len(preset.runs) * len(seeds)
        load_start = _load()
        failures: Dict[str, str] = {}
        where = "nothing to run"
        if work:
            import ray

            where = scheduler.start_ray(self.ray_address, workers)
            if where is None:
                where = "this process (no Ray runtime)"
            print(f"fluonerf-bench {preset.name}: {todo} of {total} runs on {len(work)} scene task(s) "
                  f"(seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}), {where} "
                  f"(progress: {out}/work/<scene>__seed<seed>.log)", flush=True)
            try:
                if ray.is_initialized():
                    failures = scheduler.run_tasks(preset, out, work, False)
                else:
                    failures = scheduler.run_in_process(preset, out, work, False)
            finally:
                ray.shutdown()
        elif train:
            print(f"fluonerf-bench {preset.name}: all {total} runs are stored in {out}, nothing to run", flush=True)
        merged = scheduler.collect(preset, out, seeds)
        if not train:
            stored = sum(len(run.get("seeds", [])) for run in merged["runs"].values())
            print(f"fluonerf-bench {preset.name}: trained nothing; {stored} of {total} runs are stored", flush=True)
        merged["meta"] = {
            "preset": preset.name,
            "description": preset.description,
            "workers": workers,
            "ray": where,
            "resumed_runs": total - todo,
            "seeds": seeds,
            "failed": failures,
            "threads": preset.threads,
            "device": preset.device,
            "rays_per_batch": preset.rays_per_batch,
            "model_options": dict(preset.model_options),
            "eval_fractions": list(preset.eval_fractions),
            "total_wall_s": time.perf_counter() - started,
            "load_average_start": load_start,
            "load_average_end": _load(),
            "cpu_count": os.cpu_count(),
            "command": shlex.join(["fluonerf-bench", *sys.argv[1:]]),
        }
        for message in failures.values():
            print(f"fluonerf-bench: FAILED {message}", flush=True)
        if not merged["runs"]:
            raise SystemExit(f"fluonerf-bench: no run finished ({len(failures)} failure(s) above)")
        summary = write_report(merged, out, self.plots)
        merged["meta"]["total_wall_s"] = time.perf_counter() - started
        _write_atomic(out / "results.json", json.dumps(merged, indent=1, default=str))
        _write_record(merged, out)
        print(f"fluonerf-bench {preset.name}: done in {merged['meta']['total_wall_s'] / 60:.1f} min", flush=True)
        _print_findings(summary["findings"], out)
        if failures:
            raise SystemExit(f"fluonerf-bench: {len(failures)} failure(s) (see above); the report covers the runs that finished; "
                             "--resume retries only the missing runs")


    @staticmethod
    def _rescore(preset: Preset, out: Path, seeds: List[int]) -> None:
        from rich.progress import track

        from fluonerf_ns.bench.worker import rescore_run, stored_run_record

        found = [(run, seed, stored_run_record(out, preset, run, seed)) for run in preset.runs for seed in seeds]
        stored = [(run, seed, record) for run, seed, record in found if record is not None]
        added = 0
        for run, seed, (path, record) in track(stored, description=f"fluonerf-bench: rescoring {len(stored)} stored runs"):
            rows = rescore_run(path, record)
            added += bool(rows)
            if rows:
                print(f"fluonerf-bench: {run.key} (seed {seed}): added {', '.join(rows)}", flush=True)
        print(f"fluonerf-bench: rescored {len(stored)} stored runs, {added} gained rows", flush=True)


def _write_atomic(path: Path, text: str) -> None:
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(text)
    os.replace(temporary, path)


def _write_record(results: Dict, out: Path) -> None:
    """OUTPUT_DIR/record.json: the run's metrics and timings in the committed-records format (docs/records/)."""
    from fluonerf_ns.results.bench_record import bench_record
    from fluonerf_ns.utils.records import write_record

    command = results.get("meta", {}).get("command") or shlex.join(["fluonerf-bench", *sys.argv[1:]])
    write_record(bench_record(results, command), out / "record.json")


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover
        return "?"


def _print_findings(findings, out: Path) -> None:
    from fluonerf_ns.bench.report import verdict_text

    for f in findings:
        print(f"({f['finding']}) {f['claim']}: {verdict_text(f).upper()} - {f['summary']}", flush=True)
    print(f"tables and figures: {out}/report.md, results.json, curves.csv, per_light.csv, bench_*.png; "
          f"record for docs/records/: {out}/record.json", flush=True)


def entrypoint() -> None:
    tyro.cli(Bench).main()


if __name__ == "__main__":
    entrypoint()
