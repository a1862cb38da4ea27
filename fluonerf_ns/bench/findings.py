"""The paper's five findings, tested on the bench's results (each with its numbers and a verdict).

The results object is the bench's ``results.json``: ``runs[key]`` with ``scene``, ``method``,
``family``, ``backbone``, ``heads``, ``training_set``, ``curve`` (one entry per evaluation: step,
times, ``summary`` per light, and with several seeds their mean and ``spread_summary``) and
``references[scene]`` (oracles and fit residuals).

Findings 1-4 are tested for each kind of fluonerf radiance heads in the results ('free', the
paper's, and 'structured'): every row names its heads, and ``verdicts`` holds one verdict per kind;
``verdict`` is the free heads' (the paper's method). Verdicts are 'supported', 'partly supported',
'not supported' or 'not tested' (a run is missing). A gap counts only beyond ``seeds.margin_db``:
the larger seed spread of the two rows compared, at least ``TIE_DB``; within it the rows are tied,
which 'at least as good as' accepts.
"""

from __future__ import annotations

from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

from fluonerf_ns.bench.seeds import TIE_DB, margin_db
from fluonerf_ns.rigs import RIGS

#: each rig's test lights rich in short wavelengths (violet, blue, green) and the others: ``RIGS[rig].short_lights``
#: and ``long_lights`` (``fluonerf_ns.rigs``)
BROADBAND = ("LED-B3", "A", "D65", "FL2")


def final(run: Dict) -> Dict[str, Dict[str, float]]:
    return run["curve"][-1]["summary"]


def find_run(
    results: Dict, scene: str, family: str, backbone: str, training_set: Optional[str] = None, heads: str = "free"
) -> Optional[Dict]:
    for run in results["runs"].values():
        if run["scene"] == scene and run["family"] == family and run["backbone"] == backbone and run.get("heads", "free") == heads:
            if training_set is None or run["training_set"] == training_set:
                return run
    return None


def _our_heads(results: Dict) -> List[str]:
    """The kinds of fluonerf radiance heads the findings are tested for, the paper's first."""
    present = {r.get("heads", "free") for r in results["runs"].values() if r["family"] == "fluonerf"}
    return [h for h in ("free", "structured") if h in present]


def _run_pairs(results: Dict, other: str, fluorescent: bool) -> Iterator[Tuple[str, str, str, Dict, Dict]]:
    """(scene, backbone, heads, our run on the primaries, the ``other`` family's run) for every scene of
    the kind (fluorescent or not), backbone and kind of our heads where both ran."""
    for scene in _scenes(results, fluorescent=fluorescent):
        for backbone, heads in [(b, h) for b in _backbones(results) for h in _our_heads(results)]:
            ours, theirs = find_run(results, scene, "fluonerf", backbone, "primaries", heads), find_run(results, scene, other, backbone)
            if ours is not None and theirs is not None:
                yield scene, backbone, heads, ours, theirs


def _pair_row(scene: str, backbone: str, heads: str, ours: Dict, theirs: Dict) -> Dict:
    """The columns every finding's row of a ``_run_pairs`` pair starts with."""
    return {"scene": scene, "backbone": backbone, "heads": heads, "ours": ours["name"], "margin_db": margin_db(ours, theirs)}


def _value(summary: Dict, light: str, key: str = "psnr") -> float:
    return float(summary.get(light, {}).get(key, float("nan")))


def _mean(values: Sequence[float]) -> float:
    values = [v for v in values if np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def _gaps(a: Dict, b: Dict, key: str = "psnr") -> Dict[str, float]:
    """Per-light (and 'all') difference a − b of a metric of two final summaries."""
    return {light: _value(a, light, key) - _value(b, light, key) for light in a if light in b}


def _fmt(value: float, digits: int = 2) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:+.{digits}f}"


def _scenes(results: Dict, rig: Optional[str] = None, fluorescent: Optional[bool] = None) -> List[str]:
    scenes = []
    for key, spec in results["scenes"].items():
        if rig is not None and spec["rig"] != rig:
            continue
        if fluorescent is not None and (spec["scene"] != "woodwork") != fluorescent:
            continue
        scenes.append(key)
    return scenes


def _backbones(results: Dict) -> List[str]:
    order = {"cpu": 0, "fast": 1, "vanilla": 2}
    return sorted({r["backbone"] for r in results["runs"].values()}, key=lambda b: order.get(b, 9))


def _conclude(number: int, rows: List[Dict], criteria: Callable[[List[Dict]], Sequence[bool]], describe: Callable[[Dict], str]) -> Dict:
    """A finding from its rows: per kind of heads, supported when every criterion holds for its rows, partly
    when some do; ``verdict`` is the free heads' (else the first kind's); one summary per row."""
    if not rows:
        return {"finding": number, "verdict": "not tested", "rows": []}
    verdicts = {}
    for heads in dict.fromkeys(r.get("heads", "free") for r in rows):
        held = list(criteria([r for r in rows if r.get("heads", "free") == heads]))
        verdicts[heads] = "supported" if all(held) else "partly supported" if any(held) else "not supported"
    verdict = verdicts.get("free", next(iter(verdicts.values())))
    return {"finding": number, "verdict": verdict, "verdicts": verdicts, "summary": "; ".join(describe(r) for r in rows), "rows": rows}


def _beyond(gap: float, margin: float) -> str:
    """' (beyond the ±x dB spread)' / ' (within ...)' when the margin is a seed spread, '' for one seed."""
    if not np.isfinite(gap) or margin <= TIE_DB:
        return ""
    return f" ({'beyond' if abs(gap) > margin else 'within'} the {margin:.2f} dB seed spread)"


def _summary_1(r: Dict) -> str:
    reflective = (
        f"; on fluorescent pixels {_fmt(r['gap_fluorescent_vs_reflective_db'])} dB over the reflectance-only heads"
        f"{_beyond(r['gap_fluorescent_vs_reflective_db'], r['margin_fluorescent_vs_reflective_db'])}"
        if np.isfinite(r.get("gap_fluorescent_vs_reflective_db", float("nan"))) else ""
    )
    return (
        f"{r['scene']} ({r['ours']}): PSNR gain {_fmt(r['gap_all_db'])} dB overall{_beyond(r['gap_all_db'], r['margin_db'])}, "
        f"{_fmt(r['gap_short_db'])} dB under {'/'.join(r['short_lights'])} vs {_fmt(r['gap_long_db'])} dB under "
        f"{'/'.join(r['long_lights'])}, {_fmt(r['gap_fluorescent_db'])} dB on fluorescent pixels "
        f"(white balance of the exact white image: {r['wb_ceiling_short_db']:.1f} dB under the short-wavelength lights, "
        f"{r['wb_ceiling_long_db']:.1f} dB under the others, {r['wb_ceiling_fluorescent_db']:.1f} dB on fluorescent pixels; "
        f"lights where it is exact left out){reflective}"
    )


def finding_1(results: Dict) -> Dict:
    """Fluorescent scenes: fluonerf beats W-NeRF, most of all under blue, violet and green lights."""
    rows = []
    for scene, backbone, heads, ours, wnerf in _run_pairs(results, "wnerf", fluorescent=True):
        rig = results["scenes"][scene]["rig"]
        short, long = RIGS[rig].short_lights, RIGS[rig].long_lights
        gaps = _gaps(final(ours), final(wnerf))
        short, long = tuple(l for l in short if l in gaps), tuple(l for l in long if l in gaps)
        ceiling = results["references"].get(scene, {}).get("oracle_white_balance", {})
        reflective = find_run(results, scene, "fluonerf", backbone, "primaries", "reflective") if heads == "structured" else None
        rows.append(
            {
                **_pair_row(scene, backbone, heads, ours, wnerf),
                "gap_fluorescent_vs_reflective_db": (
                    _value(final(ours), "all", "psnr_fluorescent") - _value(final(reflective), "all", "psnr_fluorescent")
                    if reflective else float("nan")
                ),
                "margin_fluorescent_vs_reflective_db": margin_db(ours, reflective, key="psnr_fluorescent") if reflective else float("nan"),
                "wb_ceiling_short_db": _mean([_value(ceiling, l) for l in short]),
                "wb_ceiling_long_db": _mean([_value(ceiling, l) for l in long if np.isfinite(_value(ceiling, l))]),
                "wb_ceiling_fluorescent_db": _mean([_value(ceiling, l, "psnr_fluorescent") for l in ceiling if l != "all"]),
                "gap_all_db": gaps.get("all", float("nan")),
                "gap_short_db": _mean([gaps.get(l, float("nan")) for l in short]),
                "gap_long_db": _mean([gaps.get(l, float("nan")) for l in long]),
                "gap_fluorescent_db": _value(final(ours), "all", "psnr_fluorescent") - _value(final(wnerf), "all", "psnr_fluorescent"),
                "gap_delta_e": _value(final(wnerf), "all", "delta_e2000") - _value(final(ours), "all", "delta_e2000"),
                "per_light_db": gaps,
                "short_lights": list(short),
                "long_lights": list(long),
            }
        )
    def criteria(group):
        return (
            all(r["gap_all_db"] > r["margin_db"] for r in group),  # beats W-NeRF, beyond the seed spread
            all(r["gap_short_db"] > r["gap_long_db"] for r in group),  # more under the short-wavelength lights
        )

    return _conclude(1, rows, criteria, _summary_1)


def _summary_2(r: Dict) -> str:
    return (
        f"{r['scene']} ({r['ours']}): PSNR gain {_fmt(r['gap_all_db'])} dB overall{_beyond(r['gap_all_db'], r['margin_db'])}, "
        f"{_fmt(r['gap_edges_db'])} dB at depth edges "
        f"vs {_fmt(r['gap_nonedges_db'])} dB elsewhere; edges are {r['edge_pixel_fraction']:.0%} of pixels and hold "
        f"{_share(r['excess_error_share_at_edges'])} of RGB-NeRF's extra squared error"
    )


def finding_2(results: Dict) -> Dict:
    """fluonerf beats RGB-NeRF, whose extra error sits at depth edges."""
    rows = []
    for scene, backbone, heads, ours, rgb in _run_pairs(results, "rgbnerf", fluorescent=True):
        a, b = final(ours)["all"], final(rgb)["all"]
        excess = b.get("sse_per_pixel", float("nan")) - a.get("sse_per_pixel", float("nan"))
        excess_edges = b.get("sse_edges_per_pixel", float("nan")) - a.get("sse_edges_per_pixel", float("nan"))
        rows.append(
            {
                **_pair_row(scene, backbone, heads, ours, rgb),
                "gap_all_db": a["psnr"] - b["psnr"],
                "gap_edges_db": a.get("psnr_edges", float("nan")) - b.get("psnr_edges", float("nan")),
                "gap_nonedges_db": a.get("psnr_nonedges", float("nan")) - b.get("psnr_nonedges", float("nan")),
                "edge_pixel_fraction": a.get("edge_pixel_fraction", float("nan")),
                "excess_error_share_at_edges": excess_edges / excess if excess > 0 else float("nan"),
                "rgbnerf_error_share_at_edges": b.get("sse_edges_per_pixel", float("nan")) / b.get("sse_per_pixel", float("nan")),
                "fluonerf_error_share_at_edges": a.get("sse_edges_per_pixel", float("nan")) / a.get("sse_per_pixel", float("nan")),
            }
        )
    def criteria(group):
        return (
            all(r["gap_all_db"] > r["margin_db"] for r in group),  # beats RGB-NeRF, beyond the seed spread
            all(r["gap_edges_db"] > r["gap_nonedges_db"] for r in group),  # more at depth edges
        )

    return _conclude(2, rows, criteria, _summary_2)


def _share(value: float) -> str:
    return "n/a (no extra error)" if not np.isfinite(value) else f"{value:.0%}"


def _correlation(x: Sequence[float], y: Sequence[float]) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 3 or np.std(x[keep]) == 0 or np.std(y[keep]) == 0:
        return float("nan")
    return float(np.corrcoef(x[keep], y[keep])[0, 1])


def _summary_3(r: Dict) -> str:
    return (
        f"{r['scene']} ({r['ours']}, {r['fit']} fit), 12 LEDs vs {r['three_primaries_run']}: {_fmt(r['gap_broadband_db'])} dB under "
        f"{'/'.join(BROADBAND)}, {_fmt(r['gap_all_db'])} dB overall; correlation of the per-light gap with the "
        f"spectral-residual gap {_fmt(r['correlation_with_residual_gap'])}, with the oracle gap {_fmt(r['correlation_with_oracle_gap'])}"
    )


def finding_3(results: Dict) -> Dict:
    """Light stage: 12 primaries beat 3 under broadband lights; the gap follows the fit residuals.

    Tested with both fits of the test lights: the response-aware fit (our default) and the
    paper's point-wise spectral least squares (eq. 4), composed from the same trained models.
    """
    rows = []
    for scene in _scenes(results, rig="lightstage"):
        references = results["references"].get(scene, {})
        for fit in ("response", "spectral"):
            key = "summary" if fit == "response" else f"summary_{fit}"
            residual_12 = references.get("fits", {}).get("primaries", {}).get(fit, {})
            residual_3 = references.get("fits", {}).get("rgb", {}).get(fit, {})
            for backbone, heads in [(b, h) for b in _backbones(results) for h in _our_heads(results)]:
                twelve = find_run(results, scene, "fluonerf", backbone, "primaries", heads)
                for other_family, other_set in (("fluonerf", "rgb"), ("rgbnerf", "rgb")):
                    three = find_run(results, scene, other_family, backbone, other_set)
                    if twelve is None or three is None or key not in twelve["curve"][-1] or key not in three["curve"][-1]:
                        continue
                    gaps = _gaps(twelve["curve"][-1][key], three["curve"][-1][key])
                    lights = [l for l in gaps if l != "all"]
                    residual_gap = [
                        residual_3.get(l, {}).get("spectral_residual", float("nan")) - residual_12.get(l, {}).get("spectral_residual", float("nan"))
                        for l in lights
                    ]
                    oracle_gap = {
                        l: _value(references.get(f"oracle_primaries_{fit}", {}), l) - _value(references.get(f"oracle_rgb_{fit}", {}), l)
                        for l in lights
                    }
                    rows.append(
                        {
                            "scene": scene,
                            "backbone": backbone,
                            "heads": heads,
                            "ours": twelve["name"],
                            "margin_db": margin_db(twelve, three),
                            "fit": fit,
                            "three_primaries_run": three["name"],
                            "gap_broadband_db": _mean([gaps.get(l, float("nan")) for l in BROADBAND]),
                            "gap_all_db": gaps.get("all", float("nan")),
                            "per_light_db": {l: gaps[l] for l in lights},
                            "residual_gap": dict(zip(lights, residual_gap)),
                            "oracle_gap_db": oracle_gap,
                            "correlation_with_residual_gap": _correlation([gaps[l] for l in lights], residual_gap),
                            "correlation_with_oracle_gap": _correlation([gaps[l] for l in lights], [oracle_gap[l] for l in lights]),
                        }
                    )
    def criteria(group):
        main = [r for r in group if r["three_primaries_run"].startswith("fluonerf")] or group
        return (
            all(r["gap_broadband_db"] > r["margin_db"] for r in main),  # 12 LEDs beat 3 primaries under broadband lights
            all(np.isfinite(r["correlation_with_residual_gap"]) and r["correlation_with_residual_gap"] > 0.5 for r in main),
        )

    return _conclude(3, rows, criteria, _summary_3)


def _summary_4(r: Dict) -> str:
    return (
        f"{r['scene']} ({r['ours']}): PSNR {_fmt(r['gap_all_db'])} dB{_beyond(r['gap_all_db'], r['margin_db'])}, "
        f"ΔE2000 better by {_fmt(r['gap_delta_e'])}; "
        f"white balance of the exact white image reaches {r['oracle_white_balance_psnr']:.1f} dB (mean over the lights where it is not exact)"
    )


def finding_4(results: Dict) -> Dict:
    """Purely reflective scene: fluonerf at least as good as W-NeRF."""
    rows = []
    for scene, backbone, heads, ours, wnerf in _run_pairs(results, "wnerf", fluorescent=False):
        gaps = _gaps(final(ours), final(wnerf))
        rows.append(
            {
                **_pair_row(scene, backbone, heads, ours, wnerf),
                "gap_all_db": gaps["all"],
                "gap_delta_e": _value(final(wnerf), "all", "delta_e2000") - _value(final(ours), "all", "delta_e2000"),
                "per_light_db": gaps,
                "oracle_white_balance_psnr": _mean(
                    [v.get("psnr", float("nan")) for l, v in results["references"].get(scene, {}).get("oracle_white_balance", {}).items() if l != "all"]
                ),
            }
        )
    # not worse than W-NeRF beyond the seed spread
    return _conclude(4, rows, lambda group: (all(r["gap_all_db"] >= -r["margin_db"] for r in group),), _summary_4)


def time_to_reach(curve: List[Dict], target: float, clock: str = "train_wall_s") -> float:
    """Training time at which a curve first reaches ``target`` PSNR, interpolated linearly
    between evaluations (from (0 s, first PSNR) before the first); inf if never."""
    previous_time, previous_psnr = 0.0, None
    for point in curve:
        psnr, time = point["summary"]["all"]["psnr"], point[clock]
        if psnr >= target:
            if previous_psnr is None or psnr == previous_psnr:
                return float(time)
            return float(previous_time + (target - previous_psnr) / (psnr - previous_psnr) * (time - previous_time))
        previous_time, previous_psnr = time, psnr
    return float("inf")


def finding_5(results: Dict) -> Dict:
    """Time to a given PSNR: fluonerf fast vs fluonerf-vanilla, same CPU, same (interleaved) run."""
    rows = []
    for scene in results["scenes"]:
        vanilla = find_run(results, scene, "fluonerf", "vanilla", "primaries")
        for backbone in ("cpu", "fast"):
            fast = find_run(results, scene, "fluonerf", backbone, "primaries")
            if vanilla is None or fast is None:
                continue
            best_vanilla = max(p["summary"]["all"]["psnr"] for p in vanilla["curve"])
            best_fast = max(p["summary"]["all"]["psnr"] for p in fast["curve"])
            target = min(best_vanilla, best_fast)
            row = {"scene": scene, "fast": fast["name"], "vanilla": vanilla["name"], "target_psnr": target}
            for clock in ("train_wall_s", "train_cpu_s"):
                t_fast, t_vanilla = time_to_reach(fast["curve"], target, clock), time_to_reach(vanilla["curve"], target, clock)
                row[f"fast_{clock}"] = t_fast
                row[f"vanilla_{clock}"] = t_vanilla
                row[f"ratio_{clock}"] = t_vanilla / t_fast if t_fast > 0 else float("nan")
            row["fast_final_psnr"] = best_fast
            row["vanilla_final_psnr"] = best_vanilla
            row["per_iteration_ratio"] = (vanilla["curve"][-1]["train_wall_s"] / vanilla["curve"][-1]["step"]) / (
                fast["curve"][-1]["train_wall_s"] / fast["curve"][-1]["step"]
            )
            rows.append(row)
    if not rows:
        return {"finding": 5, "verdict": "measured" if rows else "not tested", "rows": []}
    summary = "; ".join(
        f"{r['scene']}: to reach {r['target_psnr']:.2f} dB (the lower of the two best PSNRs) {r['vanilla']} needed "
        f"{r['vanilla_train_wall_s']:.0f} s and {r['fast']} {r['fast_train_wall_s']:.1f} s of training (wall), ratio "
        f"{r['ratio_train_wall_s']:.0f}x (CPU time {r['ratio_train_cpu_s']:.0f}x; per iteration {r['per_iteration_ratio']:.0f}x); "
        f"best PSNR {r['fast_final_psnr']:.2f} vs {r['vanilla_final_psnr']:.2f} dB"
        for r in rows
    )
    return {"finding": 5, "verdict": "measured", "summary": summary, "rows": rows}


FINDINGS = {
    1: ("On fluorescent scenes fluonerf beats W-NeRF, most of all under blue, violet and green lights", finding_1),
    2: ("fluonerf beats RGB-NeRF, whose extra error sits at depth edges", finding_2),
    3: ("Light stage: 12 primaries beat 3 under broadband lights, the gap following the spectral-fit residuals", finding_3),
    4: ("On the purely reflective scene fluonerf is at least as good as W-NeRF", finding_4),
    5: ("Time to reach a given PSNR: fluonerf (fast) vs fluonerf-vanilla", finding_5),
}


def all_findings(results: Dict) -> List[Dict]:
    out = []
    for number, (claim, function) in FINDINGS.items():
        try:
            result = function(results)
        except (KeyError, ValueError, ZeroDivisionError) as error:  # a partial bench still reports the rest
            result = {"finding": number, "verdict": "not tested", "summary": f"error: {error}", "rows": []}
        result["claim"] = claim
        result.setdefault("summary", "no runs for this comparison in the preset")
        out.append(result)
    return out
