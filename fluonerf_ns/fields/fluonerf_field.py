"""The fast FluoNeRF field: nerfacto's hash-grid density, shared, and one RGB head per primary."""

from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import Tensor

from nerfstudio.cameras.rays import RaySamples
from nerfstudio.field_components.field_heads import FieldHeadNames
from nerfstudio.fields.base_field import get_normalized_directions
from nerfstudio.fields.nerfacto_field import NerfactoField

from fluonerf_ns.fields.primary_heads import PrimaryHeads
from fluonerf_ns.fields.structured_heads import PrimaryResponses, StructuredHeadOptions, StructuredRadianceHeads

PRIMARY_RGB = "primary_rgb"
"""Field output: per-primary linear radiance [R, S, C, 3]."""
DENSITY = FieldHeadNames.DENSITY
"""Field output: the shared density [R, S, 1] (where nerfstudio's ``Field.forward`` puts it)."""
ACTIVE_PRIMARIES = "active_primaries"
"""``ray_samples.metadata`` entry: bool [R, C], head c runs only on rays where it is True."""
WARMUP_RGB = "warmup_rgb"
"""Field output during the geometry warm-up of structured heads: the free heads' radiance [R, S, C, 3]."""
WARMUP = "geometry_warmup"
"""``ray_samples.metadata`` entry: the field also runs its warm-up heads (``WARMUP_RGB``)."""


def with_active_primaries(ray_samples: RaySamples, active: Optional[Tensor]) -> RaySamples:
    """``ray_samples`` telling the field which heads each ray needs (None: all of them)."""
    if active is not None:
        ray_samples.metadata = {**(ray_samples.metadata or {}), ACTIVE_PRIMARIES: active}
    return ray_samples


def active_primaries(ray_samples: RaySamples) -> Optional[Tensor]:
    return (ray_samples.metadata or {}).get(ACTIVE_PRIMARIES)


def with_warmup(ray_samples: RaySamples, warmup: bool) -> RaySamples:
    """``ray_samples`` asking the field for its warm-up heads' radiance too (``WARMUP_RGB``)."""
    if warmup:
        ray_samples.metadata = {**(ray_samples.metadata or {}), WARMUP: True}
    return ray_samples


def warmup_outputs(warmup_heads: Optional[PrimaryHeads], ray_samples: RaySamples, *features: Tensor) -> Dict[str, Tensor]:
    """The warm-up heads' radiance of ``features`` (concatenated: the free heads' input) when the model asked for it."""
    if warmup_heads is None or not (ray_samples.metadata or {}).get(WARMUP, False):
        return {}
    return {WARMUP_RGB: warmup_heads(torch.cat(features, dim=-1), active_primaries(ray_samples))}


class FluoNeRFField(NerfactoField):
    """One volume density (hash grid + small MLP, as nerfacto) and C view-dependent RGB heads.

    The heads are free (``PrimaryHeads``, the paper's form) or, given ``responses``, physically
    structured (``StructuredRadianceHeads``: one spectral reflectance per point, specular, sparse
    fluorescence, rendered through the known primaries and camera). With ``warmup_heads``, structured
    heads get free ones beside them, which the model trains on the same density for the first
    iterations only (the geometry warm-up, ``RadianceHeadsConfig.geometry_warmup_iterations``): pass
    ``warmup_heads=True``.

    nerfstudio's ``Field.forward`` runs ``get_density`` (nerfacto's) then ``get_outputs`` (the C heads).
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
        responses: Optional[PrimaryResponses] = None,
        structured_options: StructuredHeadOptions = StructuredHeadOptions(),
        warmup_heads: bool = False,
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
        # nerfacto's constructor always builds its one RGB head; the C heads replace it, and keeping it
        # would put unused weights into every checkpoint
        del self.mlp_head
        self.structured_heads: Optional[StructuredRadianceHeads] = None
        self.warmup_heads: Optional[PrimaryHeads] = None
        free_head_args = dict(
            in_dim=self.direction_encoding.get_out_dim() + self.geo_feat_dim,
            num_layers=num_layers_color,
            layer_width=hidden_dim_color,
            implementation=implementation,
        )
        if responses is not None:
            self.structured_heads = StructuredRadianceHeads(
                responses,
                geo_dim=self.geo_feat_dim,
                direction_dim=self.direction_encoding.get_out_dim(),
                num_layers=num_layers_color,
                layer_width=hidden_dim_color,
                options=structured_options,
                num_primaries=num_primaries,
                implementation=implementation,
            )
            if warmup_heads:  # free heads beside them, trained on the same density for the first iterations
                self.warmup_heads = PrimaryHeads(num_primaries, **free_head_args)
        else:
            self.primary_heads = PrimaryHeads(num_primaries, **free_head_args)

    def get_outputs(  # type: ignore[override]
        self, ray_samples: RaySamples, density_embedding: Optional[Tensor] = None
    ) -> Dict[str, Tensor]:
        """Per-primary radiance [R, S, C, 3] of the density's features (structured heads: also the
        fluorescent part and the dye amounts)."""
        assert density_embedding is not None
        directions = get_normalized_directions(ray_samples.frustums.directions)
        encoded = self.direction_encoding(directions.reshape(-1, 3)).view(*directions.shape[:-1], -1)
        geo = density_embedding.view(*directions.shape[:-1], -1)
        if self.structured_heads is not None:
            # every primary's response comes from the same few numbers per point: nothing to skip
            heads = self.structured_heads(geo, encoded)  # radiance, and with dyes their outputs
            return {PRIMARY_RGB: heads.pop("radiance"), **heads, **warmup_outputs(self.warmup_heads, ray_samples, encoded, geo)}
        features = torch.cat([encoded, geo], dim=-1)
        return {PRIMARY_RGB: self.primary_heads(features, active_primaries(ray_samples))}
