"""The fast FluoNeRF model: nerfacto's proposal sampling and hash grid, one shared density, C heads."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Type

import numpy as np
import torch

from nerfstudio.cameras.rays import RayBundle
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes
from nerfstudio.field_components.spatial_distortions import SceneContraction
from nerfstudio.fields.density_fields import HashMLPDensityField
from nerfstudio.model_components.losses import distortion_loss, interlevel_loss
from nerfstudio.model_components.ray_samplers import ProposalNetworkSampler, UniformSampler
from nerfstudio.model_components.renderers import AccumulationRenderer, DepthRenderer
from nerfstudio.model_components.scene_colliders import NearFarCollider
from nerfstudio.models.base_model import Model
from nerfstudio.models.nerfacto import NerfactoModel, NerfactoModelConfig

from fluonerf_ns.fields.fluonerf_field import FluoNeRFField
from fluonerf_ns.models.lighting import LightingMixin, LightingModelConfig, active_rays_for, refuse_unused_options
from fluonerf_ns.models.radiance_heads import RadianceHeadsConfig, RadianceHeadsMixin

#: nerfacto options FluoNeRF's field and renderer do not use, and why
UNUSED_NERFACTO_OPTIONS = {
    "use_appearance_embedding": "a per-image appearance code could absorb each frame's light and break superposition",
    "appearance_embed_dim": "there is no appearance embedding",
    "use_average_appearance_embedding": "there is no appearance embedding",
    "predict_normals": "FluoNeRF predicts no normals",
    "orientation_loss_mult": "FluoNeRF predicts no normals",
    "pred_normal_loss_mult": "FluoNeRF predicts no normals",
    "use_gradient_scaling": "FluoNeRF's renderer does not scale gradients by distance",
}


@dataclass
class FluoNeRFModelConfig(RadianceHeadsConfig, LightingModelConfig, NerfactoModelConfig):
    """nerfacto's options, plus the superposition of C primary lights (nerfacto options FluoNeRF does
    not use are refused: ``UNUSED_NERFACTO_OPTIONS``)."""

    _target: Type = field(default_factory=lambda: FluoNeRFModel)
    hidden_dim_color: int = 64
    """Width of each primary's RGB head."""
    num_layers_color: int = 2
    """Layers of each primary's RGB head."""
    use_appearance_embedding: bool = False
    """Off: a per-image appearance code could absorb each frame's light and break superposition."""
    implementation: str = "torch"  # type: ignore[assignment]
    """'torch' runs everywhere; 'tcnn' when tiny-cuda-nn is installed."""


class FluoNeRFModel(RadianceHeadsMixin, LightingMixin, NerfactoModel):
    """FluoNeRF on nerfacto's backbone. Reuses nerfacto's parameter groups and proposal callbacks."""

    config: FluoNeRFModelConfig

    def populate_modules(self):
        # not nerfacto's populate_modules: it builds LPIPS, which downloads AlexNet's weights, and its
        # own NerfactoField, with no hook to swap either
        refuse_unused_options(self.config, FluoNeRFModelConfig, UNUSED_NERFACTO_OPTIONS)
        Model.populate_modules(self)
        self.setup_lighting()
        scene_contraction = None if self.config.disable_scene_contraction else SceneContraction(order=float("inf"))

        self.field = FluoNeRFField(
            self.scene_box.aabb,
            num_primaries=self.num_primaries,
            heads=self.head_choice(),
            hidden_dim=self.config.hidden_dim,
            num_levels=self.config.num_levels,
            max_res=self.config.max_res,
            base_res=self.config.base_res,
            features_per_level=self.config.features_per_level,
            log2_hashmap_size=self.config.log2_hashmap_size,
            num_layers_color=self.config.num_layers_color,
            hidden_dim_color=self.config.hidden_dim_color,
            spatial_distortion=scene_contraction,
            average_init_density=self.config.average_init_density,
            implementation=self.config.implementation,
        )
        self.camera_optimizer = self.config.camera_optimizer.setup(num_cameras=self.num_train_data, device="cpu")

        self.proposal_networks = torch.nn.ModuleList()
        num_prop_nets = self.config.num_proposal_iterations
        for i in range(1 if self.config.use_same_proposal_network else num_prop_nets):
            prop_net_args = self.config.proposal_net_args_list[min(i, len(self.config.proposal_net_args_list) - 1)]
            self.proposal_networks.append(
                HashMLPDensityField(
                    self.scene_box.aabb,
                    spatial_distortion=scene_contraction,
                    **prop_net_args,
                    average_init_density=self.config.average_init_density,
                    implementation=self.config.implementation,
                )
            )
        if self.config.use_same_proposal_network:
            self.density_fns = [self.proposal_networks[0].density_fn] * num_prop_nets
        else:
            self.density_fns = [network.density_fn for network in self.proposal_networks]

        def update_schedule(step):
            return np.clip(
                np.interp(step, [0, self.config.proposal_warmup], [0, self.config.proposal_update_every]),
                1,
                self.config.proposal_update_every,
            )

        initial_sampler = None
        if self.config.proposal_initial_sampler == "uniform":
            initial_sampler = UniformSampler(single_jitter=self.config.use_single_jitter)
        self.proposal_sampler = ProposalNetworkSampler(
            num_nerf_samples_per_ray=self.config.num_nerf_samples_per_ray,
            num_proposal_samples_per_ray=self.config.num_proposal_samples_per_ray,
            num_proposal_network_iterations=num_prop_nets,
            single_jitter=self.config.use_single_jitter,
            update_sched=update_schedule,
            initial_sampler=initial_sampler,
        )
        self.collider = NearFarCollider(near_plane=self.config.near_plane, far_plane=self.config.far_plane)
        self.renderer_accumulation = AccumulationRenderer()
        self.renderer_depth = DepthRenderer(method="median")
        self.renderer_expected_depth = DepthRenderer(method="expected")
        self.step = 0

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes) -> List[TrainingCallback]:
        return super().get_training_callbacks(training_callback_attributes) + self.geometry_warmup_callbacks() + self.gain_start_callbacks()

    def get_outputs(self, ray_bundle: RayBundle) -> Dict[str, torch.Tensor]:
        if self.training:
            self.camera_optimizer.apply_to_raybundle(ray_bundle)
        coeffs = self.ray_coeffs(ray_bundle)
        ray_samples, weights_list, ray_samples_list = self.proposal_sampler(ray_bundle, density_fns=self.density_fns)
        active = active_rays_for(coeffs, self.training and self.config.skip_inactive_heads)
        outputs, weights = self.render_heads(self.run_field(self.field, ray_samples, active), ray_samples, coeffs)
        weights_list.append(weights)
        ray_samples_list.append(ray_samples)
        with torch.no_grad():
            outputs["depth"] = self.renderer_depth(weights=weights, ray_samples=ray_samples)
        outputs["expected_depth"] = self.renderer_expected_depth(weights=weights, ray_samples=ray_samples)
        outputs["accumulation"] = self.renderer_accumulation(weights=weights)
        if self.training:
            outputs["weights_list"] = weights_list
            outputs["ray_samples_list"] = ray_samples_list
        for i in range(self.config.num_proposal_iterations):
            outputs[f"prop_depth_{i}"] = self.renderer_depth(weights=weights_list[i], ray_samples=ray_samples_list[i])
        return outputs

    def get_metrics_dict(self, outputs, batch):
        metrics_dict = {"psnr_linear": self.linear_psnr(outputs, batch)}
        if self.training:
            metrics_dict["distortion"] = distortion_loss(outputs["weights_list"], outputs["ray_samples_list"])
        self.camera_optimizer.get_metrics_dict(metrics_dict)
        return metrics_dict

    def get_loss_dict(self, outputs, batch, metrics_dict=None):
        self.gain_on_data_scale(outputs, batch)
        loss_dict = {"rgb_loss": self.rgb_loss(outputs, batch)}
        if self.training:
            loss_dict["interlevel_loss"] = self.config.interlevel_loss_mult * interlevel_loss(
                outputs["weights_list"], outputs["ray_samples_list"]
            )
            assert metrics_dict is not None and "distortion" in metrics_dict
            loss_dict["distortion_loss"] = self.config.distortion_loss_mult * metrics_dict["distortion"]
            self.add_structured_penalties(outputs, loss_dict, batch)
            self.camera_optimizer.get_loss_dict(loss_dict)
        return loss_dict
