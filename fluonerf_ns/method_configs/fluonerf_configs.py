"""Method registrations: ``fluonerf`` (fast, nerfacto backbone), ``fluonerf-cpu`` (sized for 2 CPU
cores) and ``fluonerf-vanilla`` (the paper's network). Their pipeline is nerfstudio's VanillaPipeline
plus per-light metrics in ``ns-eval``'s JSON (``fluonerf_ns.eval.pipeline``), as the baselines'."""

from __future__ import annotations

import copy

from nerfstudio.cameras.camera_optimizers import CameraOptimizerConfig
from nerfstudio.configs.base_config import ViewerConfig
from nerfstudio.data.datamanagers.base_datamanager import VanillaDataManager, VanillaDataManagerConfig
from nerfstudio.engine.optimizers import AdamOptimizerConfig
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
from nerfstudio.engine.trainer import TrainerConfig
from nerfstudio.plugins.types import MethodSpecification

from fluonerf_ns.data.fluonerf_dataset import FluoNeRFDataset
from fluonerf_ns.fields import head_types
from fluonerf_ns.dataparsers.fluonerf_dataparser import FluoNeRFDataParserConfig
from fluonerf_ns.eval.pipeline import PerLightPipelineConfig
from fluonerf_ns.method_configs.trainer import FluoNeRFTrainerConfig
from fluonerf_ns.models.fluonerf import FluoNeRFModelConfig
from fluonerf_ns.models.fluonerf_vanilla import FluoNeRFVanillaModelConfig


def _viewer(rays_per_chunk: int) -> ViewerConfig:
    # 127.0.0.1, not nerfstudio's 0.0.0.0: the viewer has no authentication and its render panel
    # writes camera-path files. Open it on purpose with --viewer.websocket-host 0.0.0.0 (or an SSH tunnel).
    return ViewerConfig(num_rays_per_chunk=rays_per_chunk, websocket_host="127.0.0.1")


def _datamanager(rays_per_batch: int) -> VanillaDataManagerConfig:
    return VanillaDataManagerConfig(
        _target=VanillaDataManager[FluoNeRFDataset],
        dataparser=FluoNeRFDataParserConfig(),
        train_num_rays_per_batch=rays_per_batch,
        eval_num_rays_per_batch=rays_per_batch,
    )


def _adam(lr: float, lr_final: float, max_steps: int) -> dict:
    return {
        "optimizer": AdamOptimizerConfig(lr=lr, eps=1e-15),
        "scheduler": ExponentialDecaySchedulerConfig(lr_final=lr_final, max_steps=max_steps),
    }


def _nerfacto_optimizers(lr_final: float, max_steps: int, camera_steps: int) -> dict:
    """nerfacto's optimizers: proposal networks and fields from 1e-2 to ``lr_final``, the camera from 1e-3 to 1e-4."""
    return {"proposal_networks": _adam(1e-2, lr_final, max_steps), "fields": _adam(1e-2, lr_final, max_steps),
            "camera_opt": _adam(1e-3, 1e-4, camera_steps)}


def _trainer(method_name: str, model, rays_per_batch: int, optimizers: dict, **schedule) -> FluoNeRFTrainerConfig:
    """A fluonerf method: the fluonerf data, the per-light pipeline, the viewer at the model's eval chunk,
    atomic checkpoints (``method_configs/trainer.py``)."""
    return FluoNeRFTrainerConfig(
        method_name=method_name,
        pipeline=PerLightPipelineConfig(datamanager=_datamanager(rays_per_batch), model=model),
        optimizers=optimizers,
        viewer=_viewer(model.eval_num_rays_per_chunk),
        vis="viewer",
        **schedule,
    )


fluonerf_config = _trainer(
    "fluonerf",
    FluoNeRFModelConfig(
        eval_num_rays_per_chunk=1 << 15,
        average_init_density=0.01,
        camera_optimizer=CameraOptimizerConfig(mode="SO3xR3"),
        implementation="tcnn",  # falls back to torch, with nerfstudio's warning, without tiny-cuda-nn
    ),
    rays_per_batch=4096,
    optimizers=_nerfacto_optimizers(1e-4, 200000, camera_steps=5000),
    steps_per_eval_batch=500,
    steps_per_save=2000,
    max_num_iterations=30000,
    mixed_precision=True,
)

# Sized for 2 CPU cores and small (64-256 px) scenes: 8 hash levels, a 2^15 table, 32-wide MLPs,
# fewer samples. Exact synthetic poses need no camera optimisation.
fluonerf_cpu_config = _trainer(
    "fluonerf-cpu",
    FluoNeRFModelConfig(
        eval_num_rays_per_chunk=1 << 13,
        average_init_density=0.01,
        num_levels=8,
        max_res=512,
        log2_hashmap_size=15,
        hidden_dim=32,
        hidden_dim_color=32,
        num_proposal_samples_per_ray=(48, 24),
        num_nerf_samples_per_ray=24,
        proposal_net_args_list=[
            {"hidden_dim": 16, "log2_hashmap_size": 15, "num_levels": 5, "max_res": 128, "use_linear": False},
            {"hidden_dim": 16, "log2_hashmap_size": 15, "num_levels": 5, "max_res": 256, "use_linear": False},
        ],
        camera_optimizer=CameraOptimizerConfig(mode="off"),
    ),
    rays_per_batch=1024,
    optimizers=_nerfacto_optimizers(1e-3, 2000, camera_steps=2000),
    steps_per_eval_batch=250,
    steps_per_eval_image=1000,
    steps_per_eval_all_images=1000000,
    steps_per_save=1000,
    max_num_iterations=2000,
    mixed_precision=False,
)

fluonerf_vanilla_config = _trainer(
    "fluonerf-vanilla",
    FluoNeRFVanillaModelConfig(eval_num_rays_per_chunk=1 << 12),
    rays_per_batch=2048,  # the paper's batch of 2048 rays
    optimizers={"fields": _adam(5e-4, 5e-5, 80000)},
    steps_per_eval_batch=500,
    steps_per_eval_image=5000,
    steps_per_save=5000,
    max_num_iterations=80000,  # the paper's 80k iterations
    mixed_precision=False,
)


def _heads(base: TrainerConfig, method_name: str, kind: str, **model_options) -> TrainerConfig:
    """A copy of a fluonerf config with the head type ``kind`` (a name in ``head_types.HEAD_TYPES``) and
    other head options (everything else the same, for comparisons)."""
    config = copy.deepcopy(base)
    config.method_name = method_name
    head_types.head_type(kind)  # a ValueError for a name the registry lacks
    config.pipeline.model.head_type = kind
    for name, value in model_options.items():
        setattr(config.pipeline.model, name, value)
    return config


# structured heads (one spectral reflectance per point, specular, sparse fluorescence); the same with
# fluorescence switched off is the wavelength-preserving relighting model (NeRD-like), a baseline
fluonerf_structured_cpu_config = _heads(fluonerf_cpu_config, "fluonerf-structured-cpu", "structured")
fluonerf_reflective_cpu_config = _heads(fluonerf_cpu_config, "fluonerf-reflective-cpu", "structured", num_dyes=0)
# structured heads with the per-primary residual, for what the structure cannot explain
fluonerf_residual_cpu_config = _heads(fluonerf_cpu_config, "fluonerf-residual-cpu", "structured", structured_residual=True)

fluonerf_method = MethodSpecification(
    config=fluonerf_config,
    description="FluoNeRF: one shared density, one RGB head per primary light, superposition in the loss (fast)",
)
fluonerf_cpu_method = MethodSpecification(
    config=fluonerf_cpu_config, description="FluoNeRF sized for a few CPU cores and small scenes"
)
fluonerf_vanilla_method = MethodSpecification(
    config=fluonerf_vanilla_config,
    description="FluoNeRF with the paper's network (8x256 MLP, positional encoding, coarse + fine)",
)
fluonerf_structured_cpu_method = MethodSpecification(
    config=fluonerf_structured_cpu_config,
    description="FluoNeRF (CPU size) with structured heads: one spectral reflectance per point through the known primaries and camera, specular, sparse fluorescence",
)
fluonerf_reflective_cpu_method = MethodSpecification(
    config=fluonerf_reflective_cpu_config,
    description="Reflectance-only baseline (CPU size): structured heads without fluorescence, the wavelength-preserving relighting model",
)
fluonerf_residual_cpu_method = MethodSpecification(
    config=fluonerf_residual_cpu_config,
    description="FluoNeRF (CPU size) with structured heads plus a penalised per-primary residual where the structure does not hold",
)
