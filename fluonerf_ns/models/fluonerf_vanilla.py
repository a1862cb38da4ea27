"""The paper-faithful FluoNeRF: NeRF's coarse and fine networks, each with one density and C heads."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Type

import torch
from torch.nn import Parameter

from nerfstudio.cameras.rays import RayBundle
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes
from nerfstudio.model_components.ray_samplers import PDFSampler, UniformSampler
from nerfstudio.model_components.renderers import AccumulationRenderer, DepthRenderer
from nerfstudio.model_components.scene_colliders import NearFarCollider
from nerfstudio.models.base_model import Model, ModelConfig

from fluonerf_ns.fields.fluonerf_vanilla_field import FluoNeRFVanillaField
from fluonerf_ns.fields.structured_heads import RESIDUAL_RGB
from fluonerf_ns.lights.names import DYE_AMOUNTS
from fluonerf_ns.models.lighting import LightingMixin, LightingModelConfig, active_rays_for
from fluonerf_ns.models.radiance_heads import WARMUP_RGB_LINEAR, RadianceHeadsConfig, RadianceHeadsMixin
from fluonerf_ns.models.superposition import BackgroundColor


@dataclass
class FluoNeRFVanillaModelConfig(RadianceHeadsConfig, LightingModelConfig, ModelConfig):
    """The paper's network (8 × 256 ReLU layers, positional encoding, coarse + fine), free or structured heads."""

    _target: Type = field(default_factory=lambda: FluoNeRFVanillaModel)
    num_coarse_samples: int = 64
    """Samples per ray of the coarse network."""
    num_importance_samples: int = 128
    """Additional samples per ray of the fine network, drawn from the coarse weights."""
    near_plane: float = 0.05
    """Near plane, in dataparser units (poses are scaled into [-1, 1])."""
    far_plane: float = 3.0
    """Far plane, in dataparser units."""
    base_mlp_num_layers: int = 8
    """Depth of the trunk."""
    base_mlp_layer_width: int = 256
    """Width of the trunk."""
    head_mlp_layer_width: int = 128
    """Width of each primary's output branch."""
    background_color: BackgroundColor = "black"  # type: ignore[assignment]
    """What fills transmittance left at the far plane ('black' or 'last_sample')."""
    enable_collider: bool = False
    """The near/far planes above are used instead of nerfstudio's default collider."""


class FluoNeRFVanillaModel(RadianceHeadsMixin, LightingMixin, Model):
    config: FluoNeRFVanillaModelConfig

    def populate_modules(self):
        super().populate_modules()
        self.setup_lighting()
        field_args = dict(
            num_primaries=self.num_primaries,
            base_mlp_num_layers=self.config.base_mlp_num_layers,
            base_mlp_layer_width=self.config.base_mlp_layer_width,
            head_mlp_layer_width=self.config.head_mlp_layer_width,
            heads=self.head_choice(),
        )
        self.field_coarse = FluoNeRFVanillaField(**field_args)
        self.field_fine = FluoNeRFVanillaField(**field_args)
        self.sampler_uniform = UniformSampler(num_samples=self.config.num_coarse_samples)
        self.sampler_pdf = PDFSampler(num_samples=self.config.num_importance_samples)
        self.collider = NearFarCollider(near_plane=self.config.near_plane, far_plane=self.config.far_plane)
        self.renderer_accumulation = AccumulationRenderer()
        self.renderer_depth = DepthRenderer(method="expected")

    def get_param_groups(self) -> Dict[str, List[Parameter]]:
        return {"fields": list(self.field_coarse.parameters()) + list(self.field_fine.parameters())}

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes) -> List[TrainingCallback]:
        return super().get_training_callbacks(training_callback_attributes) + self.geometry_warmup_callbacks() + self.gain_start_callbacks()

    def get_outputs(self, ray_bundle: RayBundle) -> Dict[str, torch.Tensor]:
        coeffs = self.ray_coeffs(ray_bundle)
        active = active_rays_for(coeffs, self.training and self.config.skip_inactive_heads)
        samples_uniform = self.sampler_uniform(ray_bundle)
        coarse, weights_coarse = self.render_heads(self.run_field(self.field_coarse, samples_uniform, active), samples_uniform, coeffs)
        samples_pdf = self.sampler_pdf(ray_bundle, samples_uniform, weights_coarse.detach())
        outputs, weights_fine = self.render_heads(self.run_field(self.field_fine, samples_pdf, active), samples_pdf, coeffs)
        outputs["rgb_linear_coarse"] = coarse["rgb_linear"]
        if WARMUP_RGB_LINEAR in coarse:
            outputs[WARMUP_RGB_LINEAR + "_coarse"] = coarse[WARMUP_RGB_LINEAR]
        for penalised in (DYE_AMOUNTS, RESIDUAL_RGB):  # both networks' dyes and residuals are kept small
            if penalised in coarse:
                outputs[penalised] = outputs[penalised] + coarse[penalised]
        outputs["accumulation"] = self.renderer_accumulation(weights_fine)
        outputs["depth"] = self.renderer_depth(weights_fine, samples_pdf)
        outputs["accumulation_coarse"] = self.renderer_accumulation(weights_coarse)
        return outputs

    def get_metrics_dict(self, outputs, batch):
        return {"psnr_linear": self.linear_psnr(outputs, batch)}

    def get_loss_dict(self, outputs, batch, metrics_dict=None):
        self.gain_on_data_scale(outputs, batch)
        # the paper's loss: squared error of coarse and fine renders, both composed with the ray's light
        loss_dict = {
            "rgb_loss_coarse": self.rgb_loss(outputs, batch, "rgb_linear_coarse"),
            "rgb_loss_fine": self.rgb_loss(outputs, batch, "rgb_linear"),
        }
        if self.training:
            self.add_structured_penalties(outputs, loss_dict, batch)
        return loss_dict
