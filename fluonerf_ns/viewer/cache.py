"""The primary images of the last few views, so that a light change recomposes instead of querying the field."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import torch
from torch import Tensor


def camera_key(camera, obb_box=None) -> bytes:
    """Bytes that identify a (single) camera's pose, intrinsics, size, model and crop box."""
    parts = [
        camera.camera_to_worlds,
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        camera.width.to(torch.float64),
        camera.height.to(torch.float64),
        camera.camera_type.to(torch.float64),
    ]
    if camera.distortion_params is not None:
        parts.append(camera.distortion_params)
    if camera.times is not None:
        parts.append(camera.times)
    if obb_box is not None:
        parts.extend([obb_box.R, obb_box.T, obb_box.S])
    return b"".join(torch.as_tensor(p).detach().to("cpu", torch.float64).contiguous().numpy().tobytes() for p in parts)


def weights_version(module: torch.nn.Module) -> int:
    """Changes whenever a parameter or buffer is modified in place (an optimiser step, a load)."""
    return sum(t._version for t in module.parameters()) + sum(t._version for t in module.buffers())


@dataclass
class CachedView:
    stack: Tensor
    """Linear primary images [H, W, C, 3]."""
    extras: Dict[str, Tensor]
    """Outputs that do not depend on the light (depth, accumulation, ...)."""
    fluorescent: Optional[Tensor] = None
    """The fluorescent part of each primary image [H, W, C, 3] (structured heads with dyes), else None."""


class PrimaryImageCache:
    """LRU cache of a few views' primary images (the viewer renders each view at two resolutions)."""

    def __init__(self, capacity: int = 4) -> None:
        self.capacity = capacity
        self._entries: "OrderedDict[Tuple, CachedView]" = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Tuple) -> Optional[CachedView]:
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return entry

    def put(self, key: Tuple, entry: CachedView) -> None:
        with self._lock:
            self._entries[key] = entry
            self._entries.move_to_end(key)
            while len(self._entries) > self.capacity:
                self._entries.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)
