"""C view-dependent RGB heads, one per primary light, that skip the rays they are not needed for."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from nerfstudio.field_components.mlp import MLP


class PrimaryHeads(nn.Module):
    """One small MLP per primary: features of a sample -> its linear RGB radiance under that primary.

    Radiance is non-negative and unbounded (softplus): under a dim primary a bright surface still
    has to be representable, and linear HDR values have no upper limit.

    Args:
        num_primaries: C.
        in_dim: width of the input features (direction encoding + density embedding).
        num_layers: layers of each head.
        layer_width: width of each head.
        implementation: nerfstudio MLP implementation ('torch' or 'tcnn').
    """

    def __init__(
        self, num_primaries: int, in_dim: int, num_layers: int, layer_width: int, implementation: str = "torch"
    ) -> None:
        super().__init__()
        self.num_primaries = num_primaries
        self.heads = nn.ModuleList(
            MLP(
                in_dim=in_dim,
                num_layers=num_layers,
                layer_width=layer_width,
                out_dim=3,
                activation=nn.ReLU(),
                out_activation=None,
                implementation=implementation,
            )
            for _ in range(num_primaries)
        )
        self.activation = nn.Softplus()

    def forward(self, features: Tensor, active_rays: Optional[Tensor] = None) -> Tensor:
        """Radiance [R, S, C, 3] from features [R, S, F].

        Args:
            features: per-sample features.
            active_rays: optional bool [R, C]: head c is evaluated only on rays where it is True
                (its coefficient is non-zero); elsewhere its radiance is returned as 0. A head with
                no active ray in the batch is not evaluated at all.
        """
        num_rays, num_samples = features.shape[:2]
        flat = features.reshape(-1, features.shape[-1])
        outputs = []
        for index, head in enumerate(self.heads):
            if active_rays is None or bool(active_rays[:, index].all()):
                rgb = self.activation(head(flat).float()).view(num_rays, num_samples, 3)
            else:
                rgb = features.new_zeros(num_rays, num_samples, 3, dtype=torch.float32)
                rays = torch.nonzero(active_rays[:, index], as_tuple=True)[0]
                if len(rays):
                    selected = features[rays].reshape(-1, features.shape[-1])
                    rgb[rays] = self.activation(head(selected).float()).view(len(rays), num_samples, 3)
            outputs.append(rgb)
        return torch.stack(outputs, dim=2)
