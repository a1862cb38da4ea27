"""The outputs the relighting panel shows, computed from a view's primary images when first read.

``LazyOutputs`` is the dict nerfstudio's viewer reads outputs from: each view is composed (and
display-encoded) only when the viewer asks for it, one or two per frame.
"""

from __future__ import annotations

from typing import Callable, Dict, List

from torch import Tensor

from fluonerf_ns.lights.names import FLUORESCENCE

Encode = Callable[[Tensor, Tensor], Tensor]
"""Display encoding of a linear camera-RGB image under a light: (image [..., 3], coefficients [C]) -> encoded."""

#: outputs that the panel recomposes from the primary images (everything else is cached)
VIEW_RGB = "rgb"
VIEW_FLUORESCENCE = FLUORESCENCE
VIEW_WHITE = "white_light"
VIEW_WHITE_BALANCED = "white_balanced"
VIEW_RGB_LINEAR = "rgb_linear"


def once(function: Callable[[], Tensor]) -> Callable[[], Tensor]:
    """``function``, evaluated on the first call only."""
    memo: List[Tensor] = []

    def value() -> Tensor:
        if not memo:
            memo.append(function())
        return memo[0]

    return value


class LazyOutputs(dict):
    """A dict of outputs some of which are computed when first read (``set_lazy``).

    Reading through ``[]``, ``get``, ``items``, ``values`` or ``pop`` computes a value once;
    ``keys``, ``in`` and iteration do not. The viewer lists the keys (its output dropdown) and
    reads the one or two outputs it shows.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._lazy: Dict[str, Callable[[], Tensor]] = {}

    def set_lazy(self, key: str, function: Callable[[], Tensor]) -> None:
        dict.__setitem__(self, key, None)
        self._lazy[key] = function

    def __getitem__(self, key):
        function = self._lazy.pop(key, None)
        if function is not None:
            dict.__setitem__(self, key, function())
        return dict.__getitem__(self, key)

    def __setitem__(self, key, value) -> None:
        self._lazy.pop(key, None)
        dict.__setitem__(self, key, value)

    def __delitem__(self, key) -> None:
        self._lazy.pop(key, None)
        dict.__delitem__(self, key)

    def get(self, key, default=None):
        return self[key] if key in self else default

    def pop(self, key, *default):
        if key in self:
            value = self[key]
            dict.__delitem__(self, key)
            return value
        if default:
            return default[0]
        raise KeyError(key)

    def update(self, *args, **kwargs) -> None:
        for key, value in dict(*args, **kwargs).items():
            self[key] = value

    def values(self):  # type: ignore[override]
        return [self[key] for key in self]

    def items(self):  # type: ignore[override]
        return [(key, self[key]) for key in self]

    def materialise(self) -> Dict[str, Tensor]:
        return dict(self.items())

    def __repr__(self) -> str:
        return f"LazyOutputs({list(self)})"
