"""Let nerfstudio 1.1.5 load its own checkpoints under torch >= 2.6.

torch.load defaults to ``weights_only=True`` since torch 2.6, and nerfstudio's checkpoints hold
numpy scalars (nerfstudio issue #3683), so ``ns-eval``, ``ns-render``, ``ns-viewer
--load-config`` and resuming fail. We allowlist exactly the numpy scalar reconstructor and the
numpy dtype classes, keeping ``weights_only`` on.
"""

from __future__ import annotations

import numpy as np
import torch


def _numpy_scalar_reconstructor():
    try:
        from numpy._core.multiarray import scalar  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core.multiarray import scalar  # type: ignore[no-redef]
    return scalar


def numpy_safe_globals() -> list:
    """The objects that nerfstudio checkpoints need beyond torch's default allowlist."""
    dtype_classes = sorted({type(np.dtype(scalar_type)) for scalar_type in np.sctypeDict.values()}, key=str)
    unique = list(dict.fromkeys([_numpy_scalar_reconstructor(), np.dtype, *dtype_classes]))
    return unique


def install() -> None:
    """Register the allowlist with torch (idempotent)."""
    add_safe_globals = getattr(torch.serialization, "add_safe_globals", None)
    if add_safe_globals is not None:
        add_safe_globals(numpy_safe_globals())
