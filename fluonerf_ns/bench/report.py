"""The bench's outputs: CSV and JSON tables, a markdown report and matplotlib figures."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from fluonerf_ns.bench.findings import all_findings
from fluonerf_ns.bench.seeds import mean_and_spread_text, seed_count, spread
from fluonerf_ns.bench.seeds import number_text as _num

CURVE_KEYS = (
    "psnr",
    "ssim",
    "psnr_linear",
    "ssim_linear",
    "delta_e2000",
    "chromaticity_error",
    "psnr_fluorescent",
    "delta_e2000_fluorescent",
    "psnr_edges",
    "delta_e2000_edges",
    "psnr_nonedges",
    "sse_per_pixel",
    "sse_edges_per_pixel",
)
REFERENCE_ROWS = (
    ("oracle_primaries_response", "oracle, response fit"),
    ("oracle_primaries_spectral", "oracle, spectral fit"),
    ("oracle_primaries_nonnegative_coefficients", "oracle, non-negative coefficients (former default)"),
    ("oracle_rgb_response", "oracle 3 primaries (R,G,B / 3 LEDs), response fit"),
    ("oracle_rgb_spectral", "oracle 3 primaries (R,G,B / 3 LEDs), spectral fit"),
    ("oracle_white_balance", "oracle white balance (exact white image)"),
)


def _lights(summary: Dict, order: Sequence[str] = ()) -> List[str]:
    """The lights of a summary, in the rig's order (``order``) where known."""
    lights = [k for k in summary if k != "all"]
    rank = {name: i for i, name in enumerate(order)}
    return sorted(lights, key=lambda l: (rank.get(l, len(rank)), l))


def write_csvs(results: Dict, out: Path) -> None:
    with open(out / "curves.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["scene", "run", "method", "training_set", "step", "fraction", "train_wall_s", "train_cpu_s", "eval_wall_s", *CURVE_KEYS])
        for run in results["runs"].values():
            for point in run["curve"]:
                overall = point["summary"]["all"]
                writer.writerow(
                    [run["scene"], run["name"], run["method"], run["training_set"], point["step"], point["fraction"],
                     f"{point['train_wall_s']:.3f}", f"{point['train_cpu_s']:.3f}", f"{point['eval_wall_s']:.3f}",
                     *[overall.get(k, "") for k in CURVE_KEYS]]
                )
    with open(out / "per_light.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["scene", "row", "kind", "light", *CURVE_KEYS])
        for run in results["runs"].values():
            summary = run["curve"][-1]["summary"]
            for light, metrics in summary.items():
                writer.writerow([run["scene"], run["name"], "run", light, *[metrics.get(k, "") for k in CURVE_KEYS]])
            for key in [k for k in run["curve"][-1] if k.startswith("summary_")]:
                for light, metrics in run["curve"][-1][key].items():
                    writer.writerow([run["scene"], run["name"], f"run, {key[len('summary_'):]} fit", light, *[metrics.get(k, "") for k in CURVE_KEYS]])
        for scene, refs in results["references"].items():
            for key, _ in REFERENCE_ROWS:
                for light, metrics in refs.get(key, {}).items():
                    writer.writerow([scene, key, "reference", light, *[metrics.get(k, "") for k in CURVE_KEYS]])
    with open(out / "fit_residuals.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["scene", "primaries", "metric", "light", "spectral_residual", "response_error_reflective", "response_error_fluorescent", "coeffs"])
        for scene, refs in results["references"].items():
            for primaries, by_metric in refs.get("fits", {}).items():
                for metric, fits in by_metric.items():
                    for light, fit in fits.items():
                        writer.writerow([scene, primaries, metric, light, fit["spectral_residual"], fit["response_error_reflective"],
                                         fit["response_error_fluorescent"], " ".join(f"{c:.4g}" for c in fit["coeffs"])])


def verdict_text(finding: Dict, bold: str = "") -> str:
    """'supported', or per kind of heads 'free heads: not supported; structured heads: supported'."""
    verdicts = finding.get("verdicts") or {}
    if len(verdicts) < 2:
        return f"{bold}{finding['verdict']}{bold}"
    return "; ".join(f"{heads} heads: {bold}{verdict}{bold}" for heads, verdict in verdicts.items())


def markdown_report(results: Dict, findings: List[Dict], title: str) -> str:
    lines = [f"# {title}", ""]
    meta = results.get("meta", {})
    if meta:
        lines += [
            f"Preset `{meta.get('preset')}`: {meta.get('description', '')}. Total wall time {meta.get('total_wall_s', 0) / 60:.1f} min "
            f"({meta.get('workers')} worker(s), {meta.get('threads')} torch thread(s) each, device {meta.get('device')}); "
            f"load average at start {meta.get('load_average_start', '?')}, at end {meta.get('load_average_end', '?')}.",
            "",
        ]
    seeds = results.get("seeds") or []
    if len(seeds) > 1:
        lines += [
            f"Every run was trained at {len(seeds)} seeds ({', '.join(map(str, seeds))}). Overall and fluorescent-pixel "
            "PSNRs are the mean ± half the range over the seeds; per-light columns are means. A verdict between two rows "
            "counts a gap only beyond the larger of their spreads (at least 0.1 dB).",
            "",
        ]
    lines += ["## Findings", "", "| # | claim | verdict | numbers |", "|---|---|---|---|"]
    for f in findings:
        lines.append(f"| {f['finding']} | {f['claim']} | {verdict_text(f, '**')} | {f['summary']} |")
    lines.append("")
    for scene, spec in results["scenes"].items():
        runs = [r for r in results["runs"].values() if r["scene"] == scene]
        if not runs:
            continue
        lights = _lights(runs[0]["curve"][-1]["summary"], results["references"].get(scene, {}).get("lights", ()))
        lines += [
            f"## {scene} ({spec['scene']}, {spec['rig']} rig, {spec['resolution']} px, {spec['num_train_views']} training images, "
            f"{spec['num_test_views']} test views × {len(lights)} lights)",
            "",
            "PSNR (dB, 8-bit sRGB) per test light; then overall PSNR, on fluorescent pixels, at depth edges and elsewhere, "
            "mean CIEDE2000, and training time (wall / CPU). Test lights are composed with the response-aware fit "
            "(the data sets' default: signed, non-negative composed light); rows 'by <fit> fit' compose the same renders with "
            "another fit (bench.evaluation.EXTRA_FITS): the paper's eq. 4 (spectral), the former non-negative coefficients, "
            "signed fits damped by Tikhonov τ; for structured heads also each light's spectrum rendered directly, with no fit.",
            "",
            "| row | " + " | ".join(lights) + " | all | fluor. | edges | non-edges | ΔE00 | iters | seeds | train s (wall/CPU) |",
            "|---" * (len(lights) + 9) + "|",
        ]
        for run in runs:
            point = run["curve"][-1]
            summary = point["summary"]
            overall = summary["all"]
            lines.append(
                f"| {run['name']} | " + " | ".join(_num(summary[l]["psnr"]) for l in lights)
                + f" | **{mean_and_spread_text(run)}** | {mean_and_spread_text(run, key='psnr_fluorescent')} | {_num(overall.get('psnr_edges'))} | "
                f"{_num(overall.get('psnr_nonedges'))} | {_num(overall.get('delta_e2000'))} | {point['step']} | {seed_count(run)} | "
                f"{point['train_wall_s']:.0f} / {point['train_cpu_s']:.0f} |"
            )
        for run, fit in [(r, k[len("summary_"):]) for r in runs for k in r["curve"][-1] if k.startswith("summary_")]:
            point = run["curve"][-1]
            summary = point.get(f"summary_{fit}")
            if not summary or all(abs(summary[l]["psnr"] - point["summary"][l]["psnr"]) < 0.01 for l in summary if np.isfinite(summary[l]["psnr"])):
                continue  # this fit gives the same lights (e.g. display lights, exact combinations)
            overall = summary["all"]
            how = "each light's spectrum rendered directly" if fit == "direct_spectrum" else f"test lights by {fit} fit"
            lines.append(
                f"| {run['name']}, {how} | " + " | ".join(_num(summary[l]["psnr"]) for l in lights)
                + f" | **{_num(overall['psnr'])}** | {_num(overall.get('psnr_fluorescent'))} | {_num(overall.get('psnr_edges'))} | "
                f"{_num(overall.get('psnr_nonedges'))} | {_num(overall.get('delta_e2000'))} | {point['step']} | {seed_count(run)} | |"
            )
        refs = results["references"].get(scene, {})
        for key, label in REFERENCE_ROWS:
            summary = refs.get(key)
            if not summary:
                continue
            overall = summary["all"]
            lines.append(
                f"| *{label}* | " + " | ".join(_num(summary.get(l, {}).get("psnr")) for l in lights)
                + f" | {_num(overall['psnr'])} | {_num(overall.get('psnr_fluorescent'))} | {_num(overall.get('psnr_edges'))} | "
                f"{_num(overall.get('psnr_nonedges'))} | {_num(overall.get('delta_e2000'))} | | | |"
            )
        fits = refs.get("fits", {})
        if fits:
            lines += ["", "Relative spectral-fit residual ‖L − Pa‖/‖L‖ of each test light (response fit / spectral fit):", ""]
            lines += ["| primaries | " + " | ".join(lights) + " |", "|---" * (len(lights) + 1) + "|"]
            for primaries, by_metric in fits.items():
                cells = []
                for light in lights:
                    r = by_metric.get("response", {}).get(light, {}).get("spectral_residual")
                    s = by_metric.get("spectral", {}).get(light, {}).get("spectral_residual")
                    cells.append(f"{_num(r, 3)} / {_num(s, 3)}")
                label = "training primaries" if primaries == "primaries" else "3 primaries of RGB-NeRF"
                lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------
# figures


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


STYLE = {"fluonerf": ("tab:blue", "o"), "wnerf": ("tab:orange", "s"), "rgbnerf": ("tab:green", "^")}
HEADS_STYLE = {"structured": ("tab:cyan", "D"), "reflective": ("tab:olive", "v")}


def _style(run: Dict):
    colour, marker = STYLE.get(run["family"], ("tab:gray", "x"))
    if run.get("heads") in HEADS_STYLE:
        colour, marker = HEADS_STYLE[run["heads"]]
    if run["family"] == "fluonerf" and run["training_set"] == "rgb":
        colour = "tab:purple"
    if run["backbone"] == "vanilla":
        colour = "tab:red"
    return colour, marker


def plot_error_vs_time(results: Dict, path: Path, clock: str = "train_wall_s") -> None:
    plt = _plt()
    scenes = list(results["scenes"])
    columns = min(len(scenes), 3)
    rows = math.ceil(len(scenes) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(5.2 * columns, 3.8 * rows), squeeze=False)
    for axis, scene in zip(axes.flat, scenes):
        for run in results["runs"].values():
            if run["scene"] != scene:
                continue
            colour, marker = _style(run)
            times = [0.0] + [p[clock] for p in run["curve"]]
            psnrs = np.array([p["summary"]["all"]["psnr"] for p in run["curve"]])
            seeds = seed_count(run)
            label = f"{run['name']} ({run['curve'][-1]['step']} it" + (f", {seeds} seeds)" if seeds > 1 else ")")
            axis.plot(times[1:], psnrs, marker=marker, color=colour, label=label)
            if seeds > 1:  # the band spans the seeds' range
                half = np.array([p.get("spread_summary", {}).get("all", {}).get("psnr", 0.0) for p in run["curve"]])
                axis.fill_between(times[1:], psnrs - half, psnrs + half, color=colour, alpha=0.15, linewidth=0)
        refs = results["references"].get(scene, {})
        wb = refs.get("oracle_white_balance", {}).get("all", {}).get("psnr")
        top = max((p["summary"]["all"]["psnr"] for r in results["runs"].values() if r["scene"] == scene for p in r["curve"]), default=0.0)
        if wb is not None and np.isfinite(wb) and wb < top + 6.0:
            axis.axhline(wb, color="tab:orange", linestyle=":", linewidth=1, label=f"white-balance ceiling {wb:.1f} dB")
        elif wb is not None:
            axis.plot([], [], " ", label=f"white-balance ceiling {_num(wb, 1)} dB (off the axis)")
        axis.set_xscale("log")
        axis.set_xlabel("training time, s (wall clock, log)" if clock == "train_wall_s" else "training CPU time, s (log)")
        axis.set_ylabel("PSNR, dB (all test lights)")
        axis.set_title(scene)
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=7)
    for axis in list(axes.flat)[len(scenes):]:
        axis.axis("off")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_per_light(results: Dict, path: Path) -> None:
    plt = _plt()
    scenes = [s for s in results["scenes"] if any(r["scene"] == s for r in results["runs"].values())]
    figure, axes = plt.subplots(len(scenes), 1, figsize=(10, 3.2 * len(scenes)), squeeze=False)
    for axis, scene in zip(axes[:, 0], scenes):
        runs = [r for r in results["runs"].values() if r["scene"] == scene]
        lights = _lights(runs[0]["curve"][-1]["summary"], results["references"].get(scene, {}).get("lights", ())) + ["all"]
        width = 0.8 / len(runs)
        x = np.arange(len(lights))
        for i, run in enumerate(runs):
            colour, _ = _style(run)
            values = [run["curve"][-1]["summary"][l]["psnr"] for l in lights]
            errors = [spread(run, l) for l in lights] if seed_count(run) > 1 else None
            axis.bar(x + (i - (len(runs) - 1) / 2) * width, values, width, color=colour, label=run["name"], alpha=0.85,
                     yerr=errors, error_kw=dict(elinewidth=0.8, capsize=1.5))
        refs = results["references"].get(scene, {})
        for key, label, style in (
            ("oracle_white_balance", "white-balance ceiling", ("tab:orange", "_")),
            ("oracle_rgb_response", "3-primary fit ceiling", ("tab:purple", "_")),
        ):
            summary = refs.get(key)
            if not summary:
                continue
            values = [min(summary.get(l, {}).get("psnr", np.nan), 60.0) for l in lights]
            axis.scatter(x, values, color=style[0], marker=style[1], s=400, linewidths=2, label=f"{label} (capped at 60)", zorder=3)
        axis.set_xticks(x, lights)
        axis.set_ylabel("PSNR, dB")
        seeds = max(seed_count(r) for r in runs)
        axis.set_title(f"{scene}: per test light (final evaluation" + (f"; mean of {seeds} seeds, bars: half range)" if seeds > 1 else ")"))
        finite = [v for r in runs for v in (r["curve"][-1]["summary"][l]["psnr"] for l in lights) if np.isfinite(v)]
        if finite:
            axis.set_ylim(max(0.0, min(finite) - 3.0), None)
        axis.grid(True, axis="y", alpha=0.3)
        axis.legend(fontsize=7, ncol=3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def _predictions_file(output_dir: Path, run: Dict) -> Optional[Path]:
    """The kept view's predictions of ``run`` at its first seed (or in the one-seed layout of earlier versions)."""
    from fluonerf_ns.bench.worker import predictions_path

    seed = (run.get("seeds") or [run.get("seed")])[0]
    for path in ([predictions_path(output_dir, run["scene"], run["name"], seed)] if seed is not None else []) + [
        Path(output_dir) / "predictions" / f"{run['scene']}__{run['name']}.npz"
    ]:
        if path.is_file():
            return path
    return None


def _upscale(image: np.ndarray, factor: int) -> np.ndarray:
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def plot_error_maps(results: Dict, output_dir: Path, path: Path, scene: Optional[str] = None, light: Optional[str] = None) -> bool:
    """GT, ours, |error|×10, RGB-NeRF, |error|×10 and the depth edges of one test view (paper Fig. 10)."""
    import cv2

    from fluonerf_ns.bench.evaluation import error_map
    from fluonerf_ns.eval.relighting_metrics import encode_8bit

    plt = _plt()
    candidates = [s for s in results["scenes"] if scene is None or s == scene]
    for scene_key in candidates:
        ours = next((r for r in results["runs"].values() if r["scene"] == scene_key and r["family"] == "fluonerf" and r["training_set"] == "primaries" and r["backbone"] != "vanilla"), None)
        rgb = next((r for r in results["runs"].values() if r["scene"] == scene_key and r["family"] == "rgbnerf"), None)
        if ours is None or rgb is None:
            continue
        ours_npz, rgb_npz = _predictions_file(output_dir, ours), _predictions_file(output_dir, rgb)
        if ours_npz is None or rgb_npz is None:
            continue
        ours_pred, rgb_pred = np.load(ours_npz), np.load(rgb_npz)
        keys = [k for k in ours_pred.files if k in rgb_pred.files]
        if not keys:
            continue
        chosen = [k for k in keys if light is None or k.endswith(f"|{light}")] or keys
        data_dir = output_dir / "data" / scene_key
        rows = []
        for key in chosen[:3]:
            view, light_name = key.split("|", 1)
            from fluonerf_ns.lights.names import file_safe_name

            gt = np.load(data_dir / "ground_truth" / f"{view}_{file_safe_name(light_name)}.npy")
            edges = cv2.imread(str(data_dir / "ground_truth" / "views" / f"{view}_edge_mask.png"), cv2.IMREAD_GRAYSCALE) > 127
            rows.append((light_name, gt, ours_pred[key], rgb_pred[key], edges))
        figure, axes = plt.subplots(len(rows), 6, figsize=(13, 2.3 * len(rows)), squeeze=False)
        titles = ["ground truth", f"ours ({ours['name']})", "|ours − GT| × 10", f"RGB-NeRF ({rgb['name']})", "|RGB-NeRF − GT| × 10", "depth edges"]
        factor = max(1, 128 // rows[0][1].shape[0])
        for row_axes, (light_name, gt, mine, theirs, edges) in zip(axes, rows):
            tiles = [encode_8bit(gt), encode_8bit(mine), error_map(mine, gt), encode_8bit(theirs), error_map(theirs, gt), np.repeat(edges[..., None], 3, -1).astype(float)]
            for axis, tile, title in zip(row_axes, tiles, titles):
                axis.imshow(_upscale(np.clip(tile, 0, 1), factor), interpolation="nearest")
                axis.set_xticks([])
                axis.set_yticks([])
                axis.set_title(title, fontsize=8)
            edge_err_ours = float(np.mean(np.abs(encode_8bit(mine) - encode_8bit(gt))[edges])) * 255
            edge_err_rgb = float(np.mean(np.abs(encode_8bit(theirs) - encode_8bit(gt))[edges])) * 255
            row_axes[0].set_ylabel(f"{light_name}\nedge |err| {edge_err_ours:.1f} vs {edge_err_rgb:.1f}", fontsize=8)
        figure.suptitle(f"{scene_key}: error maps (×10) near depth edges, mean 8-bit |error| on edge pixels ours vs RGB-NeRF", fontsize=9)
        figure.tight_layout()
        figure.savefig(path, dpi=110)
        plt.close(figure)
        return True
    return False


def write_report(results: Dict, output_dir: Path, plots: bool = True) -> Dict:
    output_dir = Path(output_dir)
    findings = all_findings(results)
    results["findings"] = findings
    (output_dir / "results.json").write_text(json.dumps(results, indent=1, default=str))
    (output_dir / "findings.json").write_text(json.dumps(findings, indent=1, default=str))
    write_csvs(results, output_dir)
    preset = results.get("meta", {}).get("preset", "")
    (output_dir / "report.md").write_text(markdown_report(results, findings, f"fluonerf-bench {preset}".strip()))
    written = ["results.json", "findings.json", "curves.csv", "per_light.csv", "fit_residuals.csv", "report.md"]
    if plots:
        plot_error_vs_time(results, output_dir / "bench_error_vs_time.png")
        plot_error_vs_time(results, output_dir / "bench_error_vs_cpu_time.png", clock="train_cpu_s")
        plot_per_light(results, output_dir / "bench_per_light.png")
        written += ["bench_error_vs_time.png", "bench_error_vs_cpu_time.png", "bench_per_light.png"]
        if plot_error_maps(results, output_dir, output_dir / "bench_error_maps.png"):
            written.append("bench_error_maps.png")
    return {"findings": findings, "written": written}
