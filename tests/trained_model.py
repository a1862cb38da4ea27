"""Train a small fluonerf model through the real ``ns-train`` command, for tests that need a checkpoint."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Sequence

NS_TRAIN = str(Path(sys.executable).with_name("ns-train"))


def train_with_ns_train(
    data: Path, output_dir: Path, method: str = "fluonerf-cpu", iterations: int = 30, extra: Sequence[str] = ()
) -> Path:
    """Run ns-train on CPU and return the path of the run's config.yml."""
    command = [
        NS_TRAIN, method,
        "--data", str(data),
        "--output-dir", str(output_dir),
        "--timestamp", "test",
        "--max-num-iterations", str(iterations),
        "--steps-per-save", str(iterations),
        "--vis", "tensorboard",
        "--machine.device-type", "cpu",
        "--pipeline.datamanager.train-num-rays-per-batch", "256",
        *extra,
    ]
    env = dict(os.environ, CUDA_VISIBLE_DEVICES="")
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=900)
    if result.returncode != 0:
        raise RuntimeError(f"ns-train failed ({result.returncode}):\n{result.stdout[-4000:]}\n{result.stderr[-4000:]}")
    configs = sorted(Path(output_dir).glob(f"*/{method}/test/config.yml"))
    if not configs:
        raise RuntimeError(f"ns-train wrote no config.yml under {output_dir}")
    return configs[0]
