"""Where a figure comes from: the source commit and the machine that measured it."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path


def source_commit() -> str:
    """The short commit of this package's source tree ('+' when it has uncommitted changes), or 'unknown'."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10)
        if commit.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", "fluonerf_ns"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit.stdout.strip() + ("+" if dirty.stdout.strip() else "")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_description(device: str = "cpu") -> str:
    """'2 CPU cores (AMD EPYC ...), Linux' plus the GPU's name when ``device`` is cuda."""
    text = f"{os.cpu_count()} CPU cores ({_cpu_model()}), {platform.system()}"
    if device == "cuda":
        try:
            import torch

            if torch.cuda.is_available():
                text = f"{torch.cuda.get_device_name(0)}, " + text
        except ImportError:  # pragma: no cover
            pass
    return text
