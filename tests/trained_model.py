"""Train a small fluonerf model through the real ``ns-train`` command, for tests that need a checkpoint."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence

NS_TRAIN = str(Path(sys.executable).with_name("ns-train"))


def ns_train_command(
    data: Path,
    output_dir: Path,
    method: str = "fluonerf-cpu",
    iterations: int = 30,
    extra: Sequence[str] = (),
    steps_per_save: Optional[int] = None,
    timestamp: str = "test",
    rays_per_batch: int = 256,
) -> List[str]:
    """The ns-train command line on CPU (tensorboard, no viewer); a checkpoint every ``steps_per_save``
    steps (default: only at the end)."""
    return [
        NS_TRAIN, method,
        "--data", str(data),
        "--output-dir", str(output_dir),
        "--timestamp", timestamp,
        "--max-num-iterations", str(iterations),
        "--steps-per-save", str(steps_per_save or iterations),
        "--vis", "tensorboard",
        "--machine.device-type", "cpu",
        "--pipeline.datamanager.train-num-rays-per-batch", str(rays_per_batch),
        *extra,
    ]


def ns_train_env() -> Dict[str, str]:
    return dict(os.environ, CUDA_VISIBLE_DEVICES="")


def run_config_path(output_dir: Path, method: str = "fluonerf-cpu", timestamp: str = "test") -> Path:
    configs = sorted(Path(output_dir).glob(f"*/{method}/{timestamp}/config.yml"))
    if not configs:
        raise RuntimeError(f"ns-train wrote no config.yml under {output_dir}")
    return configs[0]


def train_with_ns_train(
    data: Path,
    output_dir: Path,
    method: str = "fluonerf-cpu",
    iterations: int = 30,
    extra: Sequence[str] = (),
    steps_per_save: Optional[int] = None,
    timestamp: str = "test",
    rays_per_batch: int = 256,
) -> Path:
    """Run ns-train on CPU and return the path of the run's config.yml."""
    command = ns_train_command(data, output_dir, method, iterations, extra, steps_per_save, timestamp, rays_per_batch)
    result = subprocess.run(command, capture_output=True, text=True, env=ns_train_env(), timeout=900)
    if result.returncode != 0:
        raise RuntimeError(f"ns-train failed ({result.returncode}):\n{result.stdout[-4000:]}\n{result.stderr[-4000:]}")
    return run_config_path(output_dir, method, timestamp)
