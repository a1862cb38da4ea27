"""Method registrations of the baselines, each a copy of the matching fluonerf config with only the
model and the dataparser swapped, so that a comparison isolates the method:

- ``fluonerf-wnerf`` / ``-cpu`` / ``-vanilla``: W-NeRF (white-light frames, white balance);
- ``fluonerf-rgbnerf`` / ``-cpu`` / ``-vanilla``: RGB-NeRF (one independent field per primary).

Their pipeline is the fluonerf methods' own (``fluonerf_ns.eval.pipeline.PerLightPipelineConfig``), so
``ns-eval`` writes the same per-light metrics for every method.
"""

from __future__ import annotations

import copy
import dataclasses

from nerfstudio.engine.trainer import TrainerConfig
from nerfstudio.plugins.types import MethodSpecification

from fluonerf_ns.baselines.data import RGBNeRFDataParserConfig, WNeRFDataParserConfig
from fluonerf_ns.baselines.rgbnerf import RGBNeRFModelConfig, RGBNeRFVanillaModelConfig
from fluonerf_ns.baselines.wnerf import WNeRFModelConfig, WNeRFVanillaModelConfig
from fluonerf_ns.method_configs.fluonerf_configs import (
    fluonerf_config,
    fluonerf_cpu_config,
    fluonerf_reflective_cpu_config,
    fluonerf_residual_cpu_config,
    fluonerf_structured_cpu_config,
    fluonerf_vanilla_config,
)


def _as(config_class, source):
    """``source`` (a dataclass) re-created as its subclass ``config_class``, keeping every field but _target."""
    values = {f.name: copy.deepcopy(getattr(source, f.name)) for f in dataclasses.fields(source) if f.init and f.name != "_target"}
    return config_class(**values)


def derive(base: TrainerConfig, method_name: str, model_class, dataparser_class) -> TrainerConfig:
    """A copy of a fluonerf TrainerConfig with another model and dataparser (all options kept)."""
    config = copy.deepcopy(base)
    config.method_name = method_name
    config.pipeline.model = _as(model_class, base.pipeline.model)
    config.pipeline.datamanager.dataparser = _as(dataparser_class, base.pipeline.datamanager.dataparser)
    return config


wnerf_config = derive(fluonerf_config, "fluonerf-wnerf", WNeRFModelConfig, WNeRFDataParserConfig)
wnerf_cpu_config = derive(fluonerf_cpu_config, "fluonerf-wnerf-cpu", WNeRFModelConfig, WNeRFDataParserConfig)
wnerf_vanilla_config = derive(fluonerf_vanilla_config, "fluonerf-wnerf-vanilla", WNeRFVanillaModelConfig, WNeRFDataParserConfig)
rgbnerf_config = derive(fluonerf_config, "fluonerf-rgbnerf", RGBNeRFModelConfig, RGBNeRFDataParserConfig)
rgbnerf_cpu_config = derive(fluonerf_cpu_config, "fluonerf-rgbnerf-cpu", RGBNeRFModelConfig, RGBNeRFDataParserConfig)
rgbnerf_vanilla_config = derive(
    fluonerf_vanilla_config, "fluonerf-rgbnerf-vanilla", RGBNeRFVanillaModelConfig, RGBNeRFDataParserConfig
)
# the one-head field never skips heads
for _config in (wnerf_config, wnerf_cpu_config, wnerf_vanilla_config):
    _config.pipeline.model.skip_inactive_heads = False

_WNERF = "W-NeRF baseline: one radiance field on white-light frames (transforms_wnerf.json), relit by white balance"
_RGBNERF = "RGB-NeRF baseline: one independent field per primary (transforms_rgbnerf.json), composed linearly"

wnerf_method = MethodSpecification(config=wnerf_config, description=_WNERF + " (fast backbone)")
wnerf_cpu_method = MethodSpecification(config=wnerf_cpu_config, description=_WNERF + " (sized for CPU)")
wnerf_vanilla_method = MethodSpecification(config=wnerf_vanilla_config, description=_WNERF + " (the paper's NeRF)")
rgbnerf_method = MethodSpecification(config=rgbnerf_config, description=_RGBNERF + " (fast backbone)")
rgbnerf_cpu_method = MethodSpecification(config=rgbnerf_cpu_config, description=_RGBNERF + " (sized for CPU)")
rgbnerf_vanilla_method = MethodSpecification(config=rgbnerf_vanilla_config, description=_RGBNERF + " (the paper's NeRF)")

#: every method the benchmark knows, by name
ALL_CONFIGS = {
    "fluonerf": fluonerf_config,
    "fluonerf-cpu": fluonerf_cpu_config,
    "fluonerf-vanilla": fluonerf_vanilla_config,
    "fluonerf-structured-cpu": fluonerf_structured_cpu_config,
    "fluonerf-reflective-cpu": fluonerf_reflective_cpu_config,
    "fluonerf-residual-cpu": fluonerf_residual_cpu_config,
    "fluonerf-wnerf": wnerf_config,
    "fluonerf-wnerf-cpu": wnerf_cpu_config,
    "fluonerf-wnerf-vanilla": wnerf_vanilla_config,
    "fluonerf-rgbnerf": rgbnerf_config,
    "fluonerf-rgbnerf-cpu": rgbnerf_cpu_config,
    "fluonerf-rgbnerf-vanilla": rgbnerf_vanilla_config,
}
