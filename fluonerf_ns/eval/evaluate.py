"""Evaluate a trained FluoNeRF pipeline on a data set's test frames, per light, and the oracle ceiling."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Dict, List

import numpy as np
import torch
from rich.progress import track

from fluonerf_ns.dataparsers.fluonerf_dataparser import COEFFS_KEY
from fluonerf_ns.eval.relighting_metrics import aggregate, image_metrics, load_ground_truth, load_masks, test_frames
from fluonerf_ns.models.superposition import compose


def _frames_by_file(data_dir: Path):
    return {str((data_dir / f.file_path).resolve()): f for f in test_frames(data_dir)}


@torch.no_grad()
def evaluate_pipeline(pipeline, data_dir: Path, progress: bool = True) -> Dict:
    """Render every test frame (primaries once per view, composed per light) and score it.

    The pipeline must be set up with ``test_mode='test'`` so its eval dataset is the test split.
    Returns ``{"per_frame": [...], "summary": {light: metrics}}``.
    """
    model = pipeline.model.eval()
    dataset = pipeline.datamanager.eval_dataset
    frames = _frames_by_file(Path(data_dir))
    cameras = dataset.cameras
    coeffs_all = cameras.metadata[COEFFS_KEY]
    primaries_cache: Dict[str, torch.Tensor] = {}
    rows: List[Dict] = []
    indices = range(len(dataset))
    for index in track(indices, description="evaluating test views") if progress else indices:
        path = str(Path(dataset.image_filenames[index]).resolve())
        frame = frames.get(path)
        if frame is None:
            continue
        if frame.view_id not in primaries_cache:
            camera = cameras[index : index + 1]
            primaries_cache[frame.view_id] = model.render_primary_images(camera)  # [C, H, W, 3]
        stack = primaries_cache[frame.view_id]
        predicted = compose(stack.permute(1, 2, 0, 3), coeffs_all[index]).cpu().numpy()
        gt = load_ground_truth(frame)
        metrics = image_metrics(predicted, gt, load_masks(frame), exposure=model.config.display_exposure)
        rows.append({"file_path": frame.file_path, "light": frame.light_name, "view": frame.view_id, "metrics": metrics})
    if not rows:
        raise ValueError(f"{data_dir}: no test frame of transforms.json matched the pipeline's test split")
    return {"per_frame": rows, "summary": aggregate(rows)}


def reference_rows(data_dir: Path, predict: Callable, metrics: Callable = image_metrics, primaries_key: str = "primaries") -> Dict:
    """Score ``predict(frame, stack)`` on every test frame, ``stack`` [C, H, W, 3] being the view's
    exact ground-truth primary images (written by fluonerf-synth): the oracle and other ceilings."""
    data_dir = Path(data_dir)
    rows = []
    for frame in test_frames(data_dir):
        stack_path = data_dir / "ground_truth" / "views" / f"{frame.view_id}_{primaries_key}.npy"
        if not stack_path.is_file():
            raise FileNotFoundError(f"{stack_path}: no exact primary images (made by fluonerf-synth) for the oracle")
        predicted = predict(frame, np.load(stack_path).astype(np.float64))
        row_metrics = metrics(predicted, load_ground_truth(frame), load_masks(frame))
        rows.append({"file_path": frame.file_path, "light": frame.light_name, "view": frame.view_id, "metrics": row_metrics})
    return {"per_frame": rows, "summary": aggregate(rows)}


def oracle_rows(data_dir: Path, coeffs_by_file: Dict[str, np.ndarray], primaries_key: str = "primaries") -> Dict:
    """The oracle: exact ground-truth primary images composed with the given coefficients per test frame.

    Only the fit of each light onto the primaries is wrong here; it is the ceiling of any learned model.
    """
    return reference_rows(
        data_dir, lambda frame, stack: np.einsum("c,chwk->hwk", coeffs_by_file[frame.file_path], stack), primaries_key=primaries_key
    )


def markdown_table(summary: Dict[str, Dict[str, float]], keys=("psnr", "psnr_linear", "ssim", "delta_e2000", "chromaticity_error")) -> str:
    """A markdown table of a summary, one row per light, 'all' last."""
    lights = [k for k in summary if k != "all"] + (["all"] if "all" in summary else [])
    lines = ["| light | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for light in lights:
        values = [summary[light].get(k, float("nan")) for k in keys]
        lines.append(f"| {light} | " + " | ".join(f"{v:.3f}" if k.startswith("ssim") or "error" in k else f"{v:.2f}" for k, v in zip(keys, values)) + " |")
    return "\n".join(lines)
