"""Per-light metrics of a trained pipeline and of the reference rows (oracles), for the bench.

Every row uses ``fluonerf_ns.eval.relighting_metrics.image_metrics`` (PSNR / SSIM on 8-bit sRGB,
linear PSNR / SSIM, CIEDE2000, normalised colour, masked to fluorescent pixels and depth edges)
plus a few numbers about where the error sits (``where_metrics``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from fluonerf_ns.baselines.white_balance import dataset_camera, white_balance_gains
from fluonerf_ns.dataparsers.fluonerf_dataparser import COEFFS_KEY
from fluonerf_ns.eval.relighting_metrics import (
    _psnr,
    aggregate,
    encode_8bit,
    image_metrics,
    load_ground_truth,
    load_masks,
    test_frames,
)
from fluonerf_ns.eval.evaluate import reference_rows
from fluonerf_ns.models.superposition import compose
from fluonerf_ns.spectra.camera import camera_sensitivities
from fluonerf_ns.spectra.fitting import LightFitConfig, fit_light
from fluonerf_ns.spectra.lights import read_spectra_csv


def where_metrics(predicted: np.ndarray, gt: np.ndarray, masks: Dict[str, np.ndarray], exposure: float = 1.0) -> Dict[str, float]:
    """PSNR off the depth edges, and the squared 8-bit error summed on and off them (per pixel)."""
    pred_8, gt_8 = encode_8bit(predicted, exposure), encode_8bit(gt, exposure)
    squared = np.sum((pred_8 - gt_8) ** 2, axis=-1)
    metrics = {"sse_per_pixel": float(np.mean(squared))}
    edges = masks.get("edges")
    if edges is not None:
        metrics["psnr_nonedges"] = _psnr(pred_8, gt_8, ~edges)
        metrics["sse_edges_per_pixel"] = float(np.sum(squared[edges]) / squared.size)
        metrics["edge_pixel_fraction"] = float(np.mean(edges))
    return metrics


def frame_metrics(predicted: np.ndarray, gt: np.ndarray, masks: Dict[str, np.ndarray], exposure: float = 1.0) -> Dict[str, float]:
    metrics = image_metrics(predicted, gt, masks, exposure=exposure)
    metrics.update(where_metrics(predicted, gt, masks, exposure))
    return metrics


#: fits a learned model is also scored with, beside the data set's own (``summary_<name>``); the primary
#: images are the same, only the coefficients differ
EXTRA_FITS: Dict[str, Dict] = {
    "spectral": {"metric": "spectral"},  # the paper's eq. 4
    "nonnegative_coefficients": {"constraint": "nonnegative_coefficients", "tikhonov": 0.0},  # the former default
    "tikhonov_1e-4": {"tikhonov": 1e-4},  # signed, damped: less amplification of the primaries' errors
    "tikhonov_1e-2": {"tikhonov": 1e-2},
}


def fit_config(name: str, camera: str) -> LightFitConfig:
    """The LightFitConfig of a fit named in EXTRA_FITS (or a metric name: 'response', 'spectral')."""
    options = EXTRA_FITS.get(name, {"metric": name})
    return LightFitConfig(camera=camera, **options)


@torch.no_grad()
def evaluate_run(pipeline, data_dir: Path, keep_views: Sequence[str] = (), extra_fits: Sequence[str] = tuple(EXTRA_FITS)) -> Dict:
    """Metrics of every test frame (primaries rendered once per view, composed per light).

    Test lights are composed with the coefficients the dataparser gave them (the data set's
    ``light_fit``: response-aware, signed with a non-negative composed light, by default) and, for each
    fit named in ``extra_fits`` (EXTRA_FITS), also with that fit of the light's spectrum onto the model's
    primaries (``summary_<name>``), e.g. the paper's point-wise spectral least squares or the former
    non-negative coefficients. Models without primary spectra (W-NeRF) get none.

    Returns ``{"per_frame": [...], "summary": {light: metrics}, "summary_<metric>": ...,
    "predictions": {(view, light): image}}`` with predictions kept only for ``keep_views``.
    """
    data_dir = Path(data_dir)
    model = pipeline.model
    was_training = model.training
    model.eval()
    dataset = pipeline.datamanager.eval_dataset
    frames = {str((data_dir / f.file_path).resolve()): f for f in test_frames(data_dir)}
    cameras = dataset.cameras
    coeffs_all = cameras.metadata[COEFFS_KEY]
    stacks: Dict[str, torch.Tensor] = {}
    rows: List[Dict] = []
    predictions: Dict[Tuple[str, str], np.ndarray] = {}
    exposure = float(getattr(model.config, "display_exposure", 1.0))
    alternative = _alternative_coefficients(model, data_dir, extra_fits)
    alternative_rows: Dict[str, List[Dict]] = {m: [] for m in alternative}
    for index in range(len(dataset)):
        frame = frames.get(str(Path(dataset.image_filenames[index]).resolve()))
        if frame is None:
            continue
        if frame.view_id not in stacks:
            stacks[frame.view_id] = model.render_primary_images(cameras[index : index + 1])
        predicted = compose(stacks[frame.view_id].permute(1, 2, 0, 3), coeffs_all[index]).cpu().numpy().astype(np.float64)
        gt, masks = load_ground_truth(frame), load_masks(frame)
        metrics = frame_metrics(predicted, gt, masks, exposure)
        rows.append({"file_path": frame.file_path, "light": frame.light_name, "view": frame.view_id, "metrics": metrics})
        for metric, coeffs_by_light in alternative.items():
            if frame.light_name not in coeffs_by_light:
                continue
            coeffs = torch.as_tensor(coeffs_by_light[frame.light_name], dtype=torch.float32)
            relit = compose(stacks[frame.view_id].permute(1, 2, 0, 3), coeffs).cpu().numpy().astype(np.float64)
            alternative_rows[metric].append(
                {"file_path": frame.file_path, "light": frame.light_name, "view": frame.view_id, "metrics": frame_metrics(relit, gt, masks, exposure)}
            )
        if frame.view_id in keep_views:
            predictions[(frame.view_id, frame.light_name)] = predicted.astype(np.float32)
    if was_training:
        model.train()
    if not rows:
        raise ValueError(f"{data_dir}: no test frame of transforms.json matched the pipeline's test split")
    result = {"per_frame": rows, "summary": aggregate(rows), "predictions": predictions}
    for metric, metric_rows in alternative_rows.items():
        if metric_rows:
            result[f"summary_{metric}"] = aggregate(metric_rows)
    return result


def _alternative_coefficients(model, data_dir: Path, metrics: Sequence[str]) -> Dict[str, Dict[str, np.ndarray]]:
    """{fit name: {test light: coefficients on the model's primaries}} for lights given as spectra."""
    spectra = getattr(model, "primary_spectra", None)
    if not metrics or spectra is None:
        return {}
    primaries = np.asarray(spectra, np.float64)
    lights = test_light_spectra(data_dir)
    camera = _camera(data_dir)
    return {
        metric: {
            name: fit_light(spectrum, primaries, fit_config(metric, camera), name=name, warn=False).coeffs
            for name, spectrum in lights.items()
        }
        for metric in metrics
    }


# ------------------------------------------------------------------------------------------
# references


def test_light_spectra(data_dir: Path) -> Dict[str, np.ndarray]:
    """Spectrum of every test light of a data set (from its test frames' light entries)."""
    data_dir = Path(data_dir)
    meta = json.loads((data_dir / "transforms.json").read_text())
    test_files = set(meta.get("test_filenames", []))
    spectra = {}
    for frame in meta["frames"]:
        if frame["file_path"] not in test_files:
            continue
        name = str(frame.get("light_name", "test"))
        light = frame["light"]
        if name in spectra or not isinstance(light, dict) or "spectrum" not in light:
            continue
        names, values = read_spectra_csv(data_dir / light["spectrum"])
        column = light.get("column")
        spectra[name] = values[names.index(column) if column else 0] * float(light.get("scale", 1.0))
    return spectra


def transforms_primaries(data_dir: Path, transforms_name: str = "transforms.json") -> Tuple[List[str], np.ndarray]:
    """Primary names and spectra [C, N] of one of a data set's transforms files."""
    data_dir = Path(data_dir)
    meta = json.loads((data_dir / transforms_name).read_text())
    names, values = read_spectra_csv(data_dir / meta["primary_spectra"])
    return list(meta["primaries"]), np.stack([values[names.index(p)] for p in meta["primaries"]])


def basis_change(primary_spectra: np.ndarray, gt_spectra: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
    """M [C_gt, C] with primary_spectra ≈ (M.T @ gt_spectra): other primaries in terms of the ground-truth ones."""
    solution, *_ = np.linalg.lstsq(gt_spectra.T, primary_spectra.T, rcond=None)  # [C_gt, C]
    residual = np.linalg.norm(gt_spectra.T @ solution - primary_spectra.T) / np.linalg.norm(primary_spectra)
    if residual > tolerance:
        raise ValueError(f"primaries are not combinations of the data set's primaries (relative residual {residual:.2g})")
    return solution


def _camera(data_dir: Path) -> str:
    meta = json.loads((Path(data_dir) / "transforms.json").read_text())
    return dataset_camera(meta, Path(data_dir))[0]


def light_fits(data_dir: Path, transforms_name: str, metric: str) -> Dict[str, Dict]:
    """Fit of every test light onto the primaries of ``transforms_name``: coefficients and residuals."""
    _, spectra = transforms_primaries(data_dir, transforms_name)
    config = fit_config(metric, _camera(data_dir))
    fits = {}
    for name, spectrum in test_light_spectra(data_dir).items():
        fit = fit_light(spectrum, spectra, config, name=name, warn=False)
        fits[name] = {
            "coeffs": fit.coeffs.tolist(),
            "spectral_residual": fit.spectral_residual,
            "response_error_reflective": fit.response_error_reflective,
            "response_error_fluorescent": fit.response_error_fluorescent,
        }
    return fits


def _reference_rows(data_dir: Path, predict) -> Dict:
    return reference_rows(data_dir, predict, metrics=frame_metrics)


def oracle(data_dir: Path, transforms_name: str = "transforms.json", metric: str = "response") -> Dict:
    """Exact primary images of ``transforms_name``'s primaries composed with each test light's fit."""
    _, gt_spectra = transforms_primaries(data_dir, "transforms.json")
    _, spectra = transforms_primaries(data_dir, transforms_name)
    change = basis_change(spectra, gt_spectra)
    fits = light_fits(data_dir, transforms_name, metric)

    def predict(frame, stack):
        coeffs = change @ np.asarray(fits[frame.light_name]["coeffs"])
        return np.einsum("c,chwk->hwk", coeffs, stack)

    result = _reference_rows(data_dir, predict)
    result["fits"] = fits
    return result


def white_balance_oracle(data_dir: Path, transforms_name: str = "transforms_wnerf.json") -> Dict:
    """W-NeRF's ceiling: the exact white-light image, white-balanced to each test light."""
    data_dir = Path(data_dir)
    meta = json.loads((data_dir / transforms_name).read_text())
    from fluonerf_ns.baselines.white_balance import translate_to_channel_primaries

    translated, summary = translate_to_channel_primaries(meta, data_dir, data_dir / transforms_name)
    white = np.asarray(summary["white_spectrum"])
    _, gt_spectra = transforms_primaries(data_dir, "transforms.json")
    solution, *_ = np.linalg.lstsq(gt_spectra.T, white, rcond=None)
    sensitivities = camera_sensitivities(summary["camera"])
    spectra = test_light_spectra(data_dir)

    def predict(frame, stack):
        white_image = np.einsum("c,chwk->hwk", solution, stack)
        return white_image * white_balance_gains(spectra[frame.light_name], white, sensitivities)

    return _reference_rows(data_dir, predict)


def error_map(predicted: np.ndarray, gt: np.ndarray, gain: float = 10.0) -> np.ndarray:
    """|predicted − gt| × gain on 8-bit sRGB values, clipped to [0, 1] (as the paper's Fig. 10)."""
    return np.clip(np.abs(encode_8bit(predicted) - encode_8bit(gt)) * gain, 0.0, 1.0)


def keep_view(data_dir: Path) -> Optional[str]:
    """The test view whose predictions the bench keeps for its figures (the first)."""
    frames = test_frames(Path(data_dir))
    return frames[0].view_id if frames else None
