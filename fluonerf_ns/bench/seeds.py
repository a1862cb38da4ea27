"""A run trained at several seeds: its mean curve and its seed spread.

The bench trains every run of a preset at each seed of ``--seeds`` and stores one record per
(run, seed). ``aggregate`` merges the records of one run into the shape of a single record, so
tables, figures and findings read the mean as they read one seed; beside every summary it puts
``spread`` (half the range over the seeds, the same nesting: light -> metric) and ``per_seed``
(the seeds' own summaries). With one seed the spread is 0 and the record is unchanged.

Half the range, not a standard deviation: with 3 seeds it is the honest statement of how far
apart the seeds landed, and "beyond the spread" then means "the mean gap exceeds how far either
method moved between seeds" (``margin_db``).
"""

from __future__ import annotations

import copy
import math
from typing import Dict, List, Mapping, Sequence

import numpy as np

#: the smallest gap a verdict counts (dB); below it two rows are tied even when both spreads are 0
TIE_DB = 0.1

#: averaged over the seeds (step and fraction are the same at every seed and stay as they are)
_CLOCKS = ("train_wall_s", "train_cpu_s", "eval_wall_s")


def _mean_spread(values: Sequence[float]):
    finite = [float(v) for v in values if v is not None and np.isfinite(v)]
    if len(finite) != len(values):
        # a metric that is infinite or missing at one seed (e.g. an exact light) stays so in the mean
        first = next((float(v) for v in values if v is not None and not np.isfinite(v)), float("nan"))
        return first, 0.0
    return float(np.mean(finite)), float((max(finite) - min(finite)) / 2.0)


def _merge_summaries(summaries: Sequence[Mapping]) -> tuple:
    """Mean and half range of summaries {light: {metric: value}} (the lights and metrics of the first)."""
    mean: Dict = {}
    spread: Dict = {}
    for light, metrics in summaries[0].items():
        mean[light], spread[light] = {}, {}
        for key, value in metrics.items():
            values = [s.get(light, {}).get(key) for s in summaries]
            if not all(isinstance(v, (int, float)) for v in values):
                mean[light][key] = value
                continue
            mean[light][key], spread[light][key] = _mean_spread(values)
    return mean, spread


def aggregate(records_by_seed: Mapping[int, Dict]) -> Dict:
    """One run's records at several seeds (seed -> record) as one record: the mean curve, point by
    point, with ``spread`` and ``per_seed`` beside each summary, and ``seeds`` the seeds merged.
    Curves are aligned by evaluation index (every seed of a run has the same fractions)."""
    seeds = sorted(records_by_seed)
    records = [records_by_seed[s] for s in seeds]
    merged = copy.deepcopy(records[0])
    merged["seeds"] = seeds
    length = min(len(r["curve"]) for r in records)
    curve: List[Dict] = []
    for index in range(length):
        points = [r["curve"][index] for r in records]
        point = copy.deepcopy(points[0])
        for clock in _CLOCKS:
            if all(clock in p for p in points):
                point[clock] = float(np.mean([p[clock] for p in points]))
        for key in [k for k in points[0] if k == "summary" or k.startswith("summary_")]:
            if not all(key in p for p in points):
                continue
            point[key], spread = _merge_summaries([p[key] for p in points])
            point[f"spread_{key}"] = spread
        point["per_seed"] = {str(s): p["summary"]["all"] for s, p in zip(seeds, points)}
        curve.append(point)
    merged["curve"] = curve
    merged.pop("per_frame", None)  # per-frame rows belong to one seed (runs_by_seed has them)
    return merged


def spread(run: Dict, light: str = "all", key: str = "psnr", summary: str = "summary") -> float:
    """Half the seed range of a run's final ``key`` under ``light`` (0 for one seed)."""
    return float(run["curve"][-1].get(f"spread_{summary}", {}).get(light, {}).get(key, 0.0))


def margin_db(a: Dict, b: Dict, light: str = "all", key: str = "psnr") -> float:
    """The gap a verdict between runs ``a`` and ``b`` needs: the larger seed spread of the two, at least TIE_DB."""
    return max(TIE_DB, spread(a, light, key), spread(b, light, key))


def seed_count(run: Dict) -> int:
    return len(run.get("seeds", [None]))


def number_text(value, digits: int = 2) -> str:
    """A table cell: '–' for a missing or NaN value, '∞' for an infinite one."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    return f"{value:.{digits}f}"


def mean_and_spread_text(run: Dict, light: str = "all", key: str = "psnr", digits: int = 2) -> str:
    """'31.25 ± 1.36' (or '31.25' for one seed)."""
    value = run["curve"][-1]["summary"].get(light, {}).get(key, float("nan"))
    if seed_count(run) < 2 or value is None or not np.isfinite(value):
        return number_text(value, digits)
    return f"{value:.{digits}f} ± {spread(run, light, key):.{digits}f}"
