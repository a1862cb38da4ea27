"""The bench's runs on Ray: one task per scene and seed, stored run by run, resumable.

A scene's runs are the ones compared with each other, so at each seed they form one task
(``worker.run_scene_logged``) and advance in interleaved slices inside it. Ray places the tasks:
on a local runtime started here by default (``num_cpus`` = workers, no dashboard, loopback only),
or on an existing cluster (``--ray-address`` or ``RAY_ADDRESS``), whose nodes must have this
package installed and see the output folder at the same path (a shared file system).
A task writes one record per finished run and seed and one per scene (``worker.run_record_path``,
``worker.scene_record_path``); the results are merged from those records (``collect``: the mean
over the seeds with its spread, ``seeds.aggregate``), so a killed bench is resumed by training only
the runs without a record.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from fluonerf_ns.bench.presets import Preset, backbone_of, method_heads
from fluonerf_ns.bench.seeds import aggregate
from fluonerf_ns.bench.worker import preset_to_json, read_record, read_run_record, scene_fingerprint, scene_record_path

Task = Tuple[str, int]
"""(scene key, seed): one Ray task."""

# relative cost of one iteration, to start the longest scenes first
_COST = {"vanilla": 50.0}
_TAIL_CHARS = 3000
_START_ATTEMPTS = 2


def scene_order(preset: Preset) -> List[str]:
    """The scenes (one task each), the most expensive first so that the last one to start is short."""
    cost: Dict[str, float] = {s.key: 0.0 for s in preset.scenes}
    for run in preset.runs:
        factor = _COST.get(backbone_of(run.method), 1.0) * (1.6 if "rgbnerf" in run.method else 1.0)
        cost[run.scene] += run.iterations * factor
    return sorted(cost, key=lambda key: -cost[key])


def missing_work(preset: Preset, output_dir: Path, seeds: Sequence[int]) -> Dict[Task, Tuple[List[str], bool]]:
    """Per (scene, seed): the runs without a valid record and whether the scene's references are missing
    (computed by the scene's first task only). The expensive scenes come first, each scene's seeds in order."""
    work: Dict[Task, Tuple[List[str], bool]] = {}
    for scene in scene_order(preset):
        references = read_record(scene_record_path(output_dir, scene), scene_fingerprint(preset, scene)) is None
        for seed in seeds:
            runs = [r.key for r in preset.runs if r.scene == scene and read_run_record(output_dir, preset, r, seed) is None]
            if runs or references:
                work[(scene, seed)] = (runs, references)
                references = False
    return work


def clear_records(output_dir: Path) -> None:
    for name in ("runs", "scenes"):
        shutil.rmtree(Path(output_dir) / "work" / name, ignore_errors=True)


def log_path(output_dir: Path, task: Task) -> Path:
    scene, seed = task
    return Path(output_dir) / "work" / f"{scene}__seed{seed}.log"


def log_tail(path: Path) -> str:
    try:
        return path.read_text(errors="replace")[-_TAIL_CHARS:]
    except OSError:
        return "(no log)"


def start_ray(address: Optional[str], workers: int) -> Optional[str]:
    """Connect to the cluster at ``address`` (or $RAY_ADDRESS), else start a local runtime. Returns where,
    or None when the local runtime did not start (the caller then runs the tasks in its own process)."""
    import ray

    address = address or os.environ.get("RAY_ADDRESS") or None
    if address:
        ray.init(address=address, log_to_driver=False)
        return address
    for attempt in range(1, _START_ATTEMPTS + 1):
        try:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, object_store_memory=128 * 1024**2)
            return f"local Ray runtime, {workers} CPU(s)"
        except Exception as error:  # noqa: BLE001 - Ray raises a bare Exception on a start-up timeout
            ray.shutdown()
            # Ray's raylet waits a fixed 15 s for its agents' port files (ray-project/ray#65983):
            # on a heavily loaded machine its start times out
            print(f"fluonerf-bench: the local Ray runtime did not start (attempt {attempt} of {_START_ATTEMPTS}): "
                  f"{str(error).splitlines()[0]}", flush=True)
    return None


def _task_name(task: Task) -> str:
    return f"{task[0]} (seed {task[1]})"


def run_in_process(preset: Preset, output_dir: Path, work: Dict[Task, Tuple[List[str], bool]], regenerate: bool) -> Dict[str, str]:
    """The scene tasks one after another in this process: what ``run_tasks`` does without Ray."""
    from fluonerf_ns.bench import worker

    output_dir = Path(output_dir).resolve()
    failures: Dict[str, str] = {}
    for index, (task, (runs, references)) in enumerate(work.items()):
        scene, seed = task
        log = log_path(output_dir, task)
        try:
            failed_runs = worker.run_scene_logged(str(log), preset, scene, runs, output_dir, regenerate, seed, references)
        except Exception as error:  # noqa: BLE001
            failures[_task_name(task)] = f"scene {_task_name(task)}: task failed: {type(error).__name__}: {error}\n{log_tail(log)}"
            continue
        for key, message in failed_runs.items():
            failures[f"{key}@{seed}"] = f"run {key} (seed {seed}): {message}\n{log_tail(log)}"
        print(f"fluonerf-bench: scene {_task_name(task)} {'done' if not failed_runs else f'{len(failed_runs)} run(s) failed'} "
              f"({len(work) - index - 1} task(s) left)", flush=True)
    return failures


def run_tasks(preset: Preset, output_dir: Path, work: Dict[Task, Tuple[List[str], bool]], regenerate: bool) -> Dict[str, str]:
    """Run the scene tasks of ``work`` on the connected Ray runtime; returns failures (key -> message and log tail)."""
    import ray

    from fluonerf_ns.bench import worker

    task = ray.remote(worker.run_scene_logged).options(
        num_cpus=1, num_gpus=1 if preset.device == "cuda" else 0, max_retries=0
    )
    output_dir = Path(output_dir).resolve()
    pending = {}
    for key, (runs, references) in work.items():
        scene, seed = key
        log = log_path(output_dir, key)
        with open(log, "a") as handle:
            handle.write(f"[{time.strftime('%H:%M:%S')}] task: runs {', '.join(runs) or 'none'} at seed {seed}; "
                         f"references {'yes' if references else 'stored'}\n")
        ref = task.remote(str(log), preset, scene, runs, output_dir, regenerate, seed, references)
        pending[ref] = key
    failures: Dict[str, str] = {}
    while pending:
        (ref,), _ = ray.wait(list(pending), num_returns=1)
        key = pending.pop(ref)
        tail = log_tail(log_path(output_dir, key))
        try:
            failed_runs = ray.get(ref)
        except Exception as error:  # noqa: BLE001 - the task died (exception, crash, lost node): report it, go on
            failures[_task_name(key)] = (f"scene {_task_name(key)}: task failed: {type(error).__name__}: "
                                         f"{str(error).splitlines()[0] if str(error) else ''}\n{tail}")
            print(f"fluonerf-bench: scene {_task_name(key)} FAILED (log {log_path(output_dir, key)})", flush=True)
            continue
        for run_key, message in failed_runs.items():
            failures[f"{run_key}@{key[1]}"] = f"run {run_key} (seed {key[1]}): {message}\n{tail}"
        state = f"{len(failed_runs)} run(s) failed" if failed_runs else "done"
        print(f"fluonerf-bench: scene {_task_name(key)} {state} ({len(pending)} task(s) left)", flush=True)
    return failures


def collect(preset: Preset, output_dir: Path, seeds: Sequence[int]) -> Dict:
    """Merge the stored records of the preset's scenes and runs, in the preset's order: ``runs`` holds each
    run's mean over the seeds it has a record for (``seeds.aggregate``), ``runs_by_seed`` the records."""
    merged: Dict = {"scenes": {}, "runs": {}, "runs_by_seed": {}, "references": {}, "generation": {}, "seeds": list(seeds)}
    for spec in preset.scenes:
        record = read_record(scene_record_path(output_dir, spec.key), scene_fingerprint(preset, spec.key))
        if record is not None:
            merged["scenes"][spec.key] = record["result"]["spec"]
            merged["generation"][spec.key] = record["result"]["generation"]
            merged["references"][spec.key] = record["result"]["references"]
    for run in preset.runs:
        if run.scene not in merged["scenes"]:
            continue
        by_seed = {}
        for seed in seeds:
            record = read_run_record(output_dir, preset, run, seed)
            if record is not None:
                by_seed[seed] = _with_derived_fields(record["result"], run.method, seed)
                merged["runs_by_seed"].setdefault(str(seed), {})[run.key] = by_seed[seed]
        if by_seed:
            merged["runs"][run.key] = aggregate(by_seed)
    return merged


def _with_derived_fields(result: Dict, method: str, seed: int) -> Dict:
    """Fields that records of earlier versions lack."""
    result.setdefault("heads", method_heads(method))
    result.setdefault("seed", seed)
    return result


def plan_json(preset: Preset, output_dir: Path, regenerate: bool, seeds: Sequence[int]) -> Dict:
    return {"preset": preset_to_json(preset), "output_dir": str(Path(output_dir).resolve()), "regenerate": regenerate, "seeds": list(seeds)}
