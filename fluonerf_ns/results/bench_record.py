"""A ``fluonerf-bench`` run as a committed record: metrics and timings only (no checkpoints, no images).

The compact results keep the shape of the bench's ``results.json`` (scenes, runs with their curves,
references, findings), so the bench's own tables and figures (``fluonerf_ns.bench.report``) draw from it.
"""

from __future__ import annotations

from typing import Any, Dict, Mapping

from fluonerf_ns.utils.provenance import machine_description, source_commit

OVERALL_KEYS = ("psnr", "ssim", "psnr_linear", "delta_e2000", "psnr_fluorescent", "psnr_edges", "psnr_nonedges")
"""Metrics kept for all test lights together; per light only the PSNR."""
CLOCK_KEYS = ("step", "fraction", "train_wall_s", "train_cpu_s", "eval_wall_s")
RUN_KEYS = ("scene", "name", "method", "family", "backbone", "heads", "training_set", "seeds", "seed")
META_KEYS = ("preset", "description", "seeds", "workers", "threads", "device", "rays_per_batch", "eval_fractions",
             "model_options", "total_wall_s", "cpu_count")
FINDING_KEYS = ("finding", "claim", "verdict", "verdicts", "summary")


def _rounded(value: Any) -> Any:
    return round(value, 4) if isinstance(value, float) else value


def compact_summary(summary: Mapping[str, Mapping[str, Any]]) -> Dict[str, Dict[str, Any]]:
    """{light: {psnr}} and {'all': the OVERALL_KEYS}."""
    return {
        light: {key: _rounded(metrics[key]) for key in (OVERALL_KEYS if light == "all" else ("psnr",)) if key in metrics}
        for light, metrics in summary.items()
    }


def compact_run(run: Mapping[str, Any]) -> Dict[str, Any]:
    compact = {key: run[key] for key in RUN_KEYS if key in run}
    compact["curve"] = []
    for point in run["curve"]:
        kept = {key: _rounded(point[key]) for key in CLOCK_KEYS if key in point}
        for key in ("summary", "spread_summary"):
            if key in point:
                kept[key] = compact_summary(point[key])
        compact["curve"].append(kept)
    return compact


def compact_results(results: Mapping[str, Any]) -> Dict[str, Any]:
    """The bench's merged results without what a table or figure does not show."""
    references = {}
    for scene, refs in results.get("references", {}).items():
        kept: Dict[str, Any] = {"lights": list(refs.get("lights", ()))}
        for key, value in refs.items():
            if key.startswith("oracle_") and isinstance(value, dict):
                kept[key] = compact_summary(value)
        references[scene] = kept
    return {
        "meta": {key: results["meta"][key] for key in META_KEYS if key in results.get("meta", {})},
        "scenes": dict(results.get("scenes", {})),
        "runs": {key: compact_run(run) for key, run in results.get("runs", {}).items()},
        "references": references,
        "findings": [{key: f[key] for key in FINDING_KEYS if key in f} for f in results.get("findings", [])],
    }


def bench_record(results: Mapping[str, Any], command: str) -> Dict[str, Any]:
    """The record of one bench run (``records.py``, kind 'bench'), ready for docs/records/."""
    meta = results.get("meta", {})
    preset = meta.get("preset", "?")
    seeds = meta.get("seeds", [])
    return {
        "kind": "bench",
        "section": "Benchmark",
        "title": f"fluonerf-bench preset {preset}, {len(seeds)} seed{'s' if len(seeds) != 1 else ''} ({', '.join(map(str, seeds))})",
        "command": command,
        "commit": source_commit(),
        "machine": machine_description(meta.get("device", "cpu")),
        "order": 20,
        "bench": compact_results(results),
    }
