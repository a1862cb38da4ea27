"""The fast FluoNeRF field: nerfacto's hash-grid density, shared, and one RGB head per primary."""

from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import Tensor

from nerfstudio.cameras.rays import RaySamples
from nerfstudio.fields.base_field import get_normalized_directions
from nerfstudio.fields.nerfacto_field import NerfactoField

from fluonerf_ns.fields.primary_heads import PrimaryHeads

PRIMARY_RGB = "primary_rgb"
DENSITY = "density"


class FluoNeRFField(NerfactoField):
    """One volume density (hash grid + small MLP, as nerfacto) and C view-dependent RGB heads.

    There is no per-image appearance embedding: it could absorb the light of each frame and
    break the superposition that ties frames under different lights together.
    """

    def __init__(
        self,
        aabb: Tensor,
        num_primaries: int,
        num_layers_color: int = 2,
        hidden_dim_color: int = 64,
        implementation: str = "torch",
        **kwargs,
    ) -> None:
        super().__init__(
            aabb,
            num_images=0,
            appearance_embedding_dim=0,
            num_layers_color=num_layers_color,
            hidden_dim_color=hidden_dim_color,
            implementation=implementation,
            **kwargs,
        )
        del self.mlp_head  # replaced by one head per primary
        self.primary_heads = PrimaryHeads(
            num_primaries,
            in_dim=self.direction_encoding.get_out_dim() + self.geo_feat_dim,
            num_layers=num_layers_color,
            layer_width=hidden_dim_color,
            implementation=implementation,
        )

    def forward(  # type: ignore[override]
        self, ray_samples: RaySamples, active_rays: Optional[Tensor] = None
    ) -> Dict[str, Tensor]:
        """Density [R, S, 1] and per-primary radiance [R, S, C, 3] (see ``PrimaryHeads``)."""
        density, density_embedding = self.get_density(ray_samples)
        directions = get_normalized_directions(ray_samples.frustums.directions)
        encoded = self.direction_encoding(directions.reshape(-1, 3)).view(*directions.shape[:-1], -1)
        features = torch.cat([encoded, density_embedding.view(*directions.shape[:-1], -1)], dim=-1)
        return {DENSITY: density, PRIMARY_RGB: self.primary_heads(features, active_rays)}
