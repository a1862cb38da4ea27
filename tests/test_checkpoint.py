"""Checkpoints written by ns-train load through nerfstudio's own eval_setup under torch >= 2.6."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import torch

from tests.tiny_dataset import write_tiny_dataset
from tests.trained_model import train_with_ns_train


def test_eval_setup_loads_a_fluonerf_checkpoint(tmp_path, monkeypatch):
    from nerfstudio.utils.eval_utils import eval_setup

    config_path = train_with_ns_train(write_tiny_dataset(tmp_path / "scene"), tmp_path / "outputs", iterations=10)
    checkpoints = list(config_path.parent.glob("nerfstudio_models/*.ckpt"))
    assert checkpoints, "ns-train wrote no checkpoint"
    # the checkpoint really holds numpy scalars, which plain weights_only loading refuses
    plain = subprocess.run(
        [sys.executable, "-c", f"import torch; torch.load({str(checkpoints[0])!r}, map_location='cpu')"],
        capture_output=True, text=True,
    )
    assert plain.returncode != 0 and "weights_only" in plain.stderr
    # ns-render looks for ffmpeg right after eval_setup: loading the model puts one on PATH, under the cache
    no_ffmpeg = [d for d in os.environ.get("PATH", "").split(os.pathsep) if d and not (Path(d) / "ffmpeg").exists()]
    monkeypatch.setenv("PATH", os.pathsep.join(no_ffmpeg))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert shutil.which("ffmpeg") is None
    _, pipeline, loaded_path, step = eval_setup(config_path, test_mode="test")
    assert Path(shutil.which("ffmpeg")).parent == tmp_path / "cache" / "fluonerf_ns" / "ffmpeg-bin"
    assert loaded_path == checkpoints[0]
    assert step == 9
    outputs = pipeline.model.get_outputs_for_camera(pipeline.datamanager.eval_dataset.cameras[0:1])
    assert outputs["rgb"].shape == (8, 8, 3) and torch.isfinite(outputs["rgb"]).all()

    # the same run's tensorboard events feed fluonerf-demo's progress bar: last step, time left, PSNR
    from fluonerf_ns.scripts.demo import TrainingEvents

    events = TrainingEvents(config_path.parent).update()
    # the last step's scalars (9), and on some runs one more write-out labelled with the iteration count (10)
    assert events.step in (9, 10) and events.eta_s is not None and 0.0 <= events.eta_s < 60.0
    assert events.psnr_db is not None and 0.0 < events.psnr_db < 60.0


def test_allowlist_is_exactly_numpy_scalar_and_dtypes():
    import numpy as np

    from fluonerf_ns.utils.checkpoint_compat import numpy_safe_globals

    allowed = numpy_safe_globals()
    assert all(obj is np.dtype or isinstance(obj, type) and issubclass(obj, np.dtype) or obj.__name__ == "scalar" for obj in allowed)
    assert any(getattr(obj, "__name__", "") == "scalar" for obj in allowed)
