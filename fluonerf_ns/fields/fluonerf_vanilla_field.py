"""The paper's network: an 8×256 ReLU MLP on positional encodings, one density, C RGB output layers
(or, given the primaries' responses, the structured heads of ``structured_heads.py``)."""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch
from torch import Tensor, nn

from nerfstudio.cameras.rays import RaySamples
from nerfstudio.field_components.encodings import NeRFEncoding
from nerfstudio.field_components.mlp import MLP
from nerfstudio.fields.base_field import Field

from fluonerf_ns.fields.fluonerf_field import PRIMARY_RGB, active_primaries, warmup_outputs
from fluonerf_ns.fields.primary_heads import PrimaryHeads
from fluonerf_ns.fields.structured_heads import PrimaryResponses, StructuredHeadOptions, StructuredRadianceHeads


class FluoNeRFVanillaField(Field):
    """NeRF (Mildenhall et al.) with its single radiance output replaced by C heads.

    Args:
        num_primaries: C.
        base_mlp_num_layers / base_mlp_layer_width / skip_connections: the trunk (8 × 256, skip at 4).
        head_mlp_layer_width: width of each primary's view-dependent output branch.
        position_frequencies / direction_frequencies: positional encoding octaves (10 and 4 in NeRF).
        responses: the primaries and camera: structured heads instead of free ones (``StructuredRadianceHeads``).
        structured_options: the structured heads' options (``StructuredHeadOptions``).
        warmup_heads: structured heads only: free heads beside them for the geometry warm-up.
    """

    def __init__(
        self,
        num_primaries: int,
        base_mlp_num_layers: int = 8,
        base_mlp_layer_width: int = 256,
        skip_connections: Tuple[int, ...] = (4,),
        head_mlp_layer_width: int = 128,
        position_frequencies: int = 10,
        direction_frequencies: int = 4,
        responses: Optional[PrimaryResponses] = None,
        structured_options: StructuredHeadOptions = StructuredHeadOptions(),
        warmup_heads: bool = False,
    ) -> None:
        super().__init__()
        self.position_encoding = NeRFEncoding(
            in_dim=3, num_frequencies=position_frequencies, min_freq_exp=0.0,
            max_freq_exp=float(position_frequencies - 1), include_input=True,
        )
        self.direction_encoding = NeRFEncoding(
            in_dim=3, num_frequencies=direction_frequencies, min_freq_exp=0.0,
            max_freq_exp=float(direction_frequencies - 1), include_input=True,
        )
        self.mlp_base = MLP(
            in_dim=self.position_encoding.get_out_dim(),
            num_layers=base_mlp_num_layers,
            layer_width=base_mlp_layer_width,
            skip_connections=skip_connections,
            out_activation=nn.ReLU(),
        )
        self.density_layer = nn.Linear(base_mlp_layer_width, 1)
        self.feature_layer = nn.Linear(base_mlp_layer_width, base_mlp_layer_width)
        self.structured_heads: Optional[StructuredRadianceHeads] = None
        self.warmup_heads: Optional[PrimaryHeads] = None
        free_head_args = dict(in_dim=base_mlp_layer_width + self.direction_encoding.get_out_dim(), num_layers=2,
                              layer_width=head_mlp_layer_width)
        if responses is not None:
            self.structured_heads = StructuredRadianceHeads(
                responses,
                geo_dim=base_mlp_layer_width,
                direction_dim=self.direction_encoding.get_out_dim(),
                num_layers=2,
                layer_width=head_mlp_layer_width,
                options=structured_options,
                num_primaries=num_primaries,
            )
            if warmup_heads:
                self.warmup_heads = PrimaryHeads(num_primaries, **free_head_args)
        else:
            self.primary_heads = PrimaryHeads(num_primaries, **free_head_args)

    def get_density(self, ray_samples: RaySamples) -> Tuple[Tensor, Tensor]:
        encoded = self.position_encoding(ray_samples.frustums.get_positions())
        trunk = self.mlp_base(encoded)
        density = nn.functional.relu(self.density_layer(trunk))
        return density, self.feature_layer(trunk)

    def get_outputs(  # type: ignore[override]
        self, ray_samples: RaySamples, density_embedding: Optional[Tensor] = None
    ) -> Dict[str, Tensor]:
        """Per-primary radiance [R, S, C, 3] of the trunk's features (nerfstudio's ``Field.forward`` adds the density;
        structured heads: also the fluorescent part and the dye amounts)."""
        assert density_embedding is not None
        directions = self.direction_encoding(ray_samples.frustums.directions)
        if self.structured_heads is not None:
            heads = self.structured_heads(density_embedding, directions)
            return {PRIMARY_RGB: heads.pop("radiance"), **heads, **warmup_outputs(self.warmup_heads, ray_samples, density_embedding, directions)}
        head_input = torch.cat([density_embedding, directions], dim=-1)
        return {PRIMARY_RGB: self.primary_heads(head_input, active_primaries(ray_samples))}
