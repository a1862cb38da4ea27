"""The method users run on a GPU, ``fluonerf`` (tiny-cuda-nn with its torch fallback, mixed precision,
SO3xR3 camera optimisation), built and trained a few steps on CPU; composition stays float32 under
autocast."""

from __future__ import annotations


import pytest
import torch

from fluonerf_ns.lights.compose import compose
from fluonerf_ns.models.superposition import render_primaries
from tests.tiny_dataset import write_tiny_dataset
from tests.trained_model import train_with_ns_train

# integers and coefficients that are exact in float32: a sum above fp16's largest finite value (65504)
PRIMARY_IMAGES = torch.tensor([[[70000.0, 1.0, 3.0], [50000.0, 2.0, 5.0], [1.0, 65504.0, 7.0]]])  # [R=1, C=3, 3]
COEFFS = torch.tensor([[2.0, 1.0, 0.5]])
EXACT = torch.tensor([[190000.5, 32756.0, 14.5]])  # Σ_c a_c I_c, by hand


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_composition_stays_float32_under_autocast(dtype):
    with torch.autocast("cpu", dtype=dtype):
        plain = torch.einsum("...c,...cd->...d", COEFFS, PRIMARY_IMAGES)  # what compose did before
        composed = compose(PRIMARY_IMAGES, COEFFS)
        rendered = render_primaries(
            PRIMARY_IMAGES[:, None].to(dtype), torch.tensor([[[1.0]]], dtype=dtype), background_color="black"
        )
    # autocast really lowers einsum's precision here: overflow in fp16, rounding in bf16 ...
    assert plain.dtype == dtype and not torch.equal(plain.float(), EXACT)
    # ... and composition is exact float32
    assert composed.dtype == torch.float32
    assert torch.equal(composed, EXACT)
    assert rendered.dtype == torch.float32


def test_composition_keeps_float64():
    composed = compose(PRIMARY_IMAGES.double(), COEFFS)
    assert composed.dtype == torch.float64 and torch.equal(composed, EXACT.double())


def test_the_gpu_method_builds_and_trains_on_cpu(tmp_path):
    from nerfstudio.field_components.encodings import HashEncoding
    from nerfstudio.utils.eval_utils import eval_setup

    from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_config

    assert fluonerf_config.mixed_precision
    assert fluonerf_config.pipeline.model.implementation == "tcnn"
    assert fluonerf_config.pipeline.model.camera_optimizer.mode == "SO3xR3"
    iterations = 3
    config_path = train_with_ns_train(
        write_tiny_dataset(tmp_path / "scene"), tmp_path / "outputs", method="fluonerf", iterations=iterations
    )
    config, pipeline, _, step = eval_setup(config_path, test_mode="val")
    assert step == iterations - 1
    assert config.mixed_precision and config.pipeline.model.camera_optimizer.mode == "SO3xR3"
    model = pipeline.model
    # without tiny-cuda-nn the hash grids fell back to torch (nerfstudio warns), and trained
    encodings = [m for m in model.modules() if isinstance(m, HashEncoding)]
    assert encodings and all(e.tcnn_encoding is None for e in encodings)
    assert all(torch.isfinite(p).all() for p in model.parameters())
    # the camera optimiser was trained: the pose corrections moved off zero, finitely
    adjustment = model.camera_optimizer.pose_adjustment
    assert adjustment.shape[-1] == 6 and torch.isfinite(adjustment).all() and adjustment.abs().max() > 0
    # nerfstudio's Trainer turns autocast off on CPU, so run a training batch under autocast here, as the
    # trainer does on a GPU: a finite loss and a float32 composition
    model.train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        ray_bundle, batch = pipeline.datamanager.next_train(0)
        outputs = model(ray_bundle)
        loss = sum(model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch)).values())
    assert outputs["rgb_linear"].dtype == torch.float32
    assert torch.isfinite(loss)
