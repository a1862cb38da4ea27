"""The measured data tests read from ``../shared/data`` (or ``$FLUONERF_SHARED_DATA``), and the rule
for when it is missing: a failure in CI (``CI=true``), a skip on a developer's machine."""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Mapping, Optional

import pytest

DEFAULT_SHARED_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def in_ci(environ: Optional[Mapping[str, str]] = None) -> bool:
    """Whether the environment says CI (``CI=true``, ``1`` or ``yes``, as CI services set it)."""
    environ = os.environ if environ is None else environ
    return environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def shared_data_dir(environ: Optional[Mapping[str, str]] = None) -> Path:
    environ = os.environ if environ is None else environ
    return Path(environ.get("FLUONERF_SHARED_DATA", DEFAULT_SHARED_DATA))


def shared_files(subdir: str, pattern: str, root: Optional[Path] = None) -> List[Path]:
    """Files ``root/subdir/pattern`` (sorted), [] when missing; never fails (safe at collection)."""
    folder = (shared_data_dir() if root is None else Path(root)) / subdir
    return sorted(folder.glob(pattern)) if folder.is_dir() else []


def require_shared_files(subdir: str, pattern: str, root: Optional[Path] = None) -> List[Path]:
    """The files, or: under CI=true the test FAILS naming the folder; elsewhere it is skipped."""
    files = shared_files(subdir, pattern, root)
    if not files:
        folder = (shared_data_dir() if root is None else Path(root)) / subdir
        message = (
            f"shared test data missing: no {pattern} under {folder.resolve()} "
            "(put the measured data at ../shared/data or set FLUONERF_SHARED_DATA)"
        )
        if in_ci():
            pytest.fail(message + "; CI=true requires it")
        pytest.skip(message)
    return files


def params_or_missing(files: List[Path]) -> list:
    """``parametrize`` values for a test per file; a single ``missing`` case when there is none, so the
    test runs and calls :func:`require_shared_files` (an empty parameter set would skip silently)."""
    return [pytest.param(path, id=path.stem) for path in files] or [pytest.param(None, id="missing")]
