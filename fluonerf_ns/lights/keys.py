"""Names of the outputs a FluoNeRF model returns, shared by the models, the viewer and the renders."""

from __future__ import annotations

from fluonerf_ns.data.light_spec import safe_name

#: the C linear per-primary images, [..., C*3], returned inside ``LightingMixin.primary_stack()``
PRIMARY_STACK = "primary_linear"


def output_name(prefix: str, name: str) -> str:
    """An output name safe for files and the viewer's dropdown."""
    return f"{prefix}_{safe_name(name)}"
