"""Structured radiance heads: the responses are the physics' integrals, linear in the light, refused without spectra."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from fluonerf_ns.fields.structured_heads import (
    FLUORESCENCE_AMOUNTS,
    FLUORESCENT_RGB,
    PrimaryResponses,
    StructuredHeadOptions,
    StructuredRadianceHeads,
    smooth_basis,
)
from fluonerf_ns.lights.compose import compose
from fluonerf_ns.lights.errors import FluoNeRFOptionError
from fluonerf_ns.spectra.camera import camera_sensitivities
from fluonerf_ns.spectra.grid import WAVELENGTH_STEP_NM, WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import display_light
from tests.test_model import make_pipeline, with_coeffs
from tests.tiny_dataset import write_tiny_dataset

PRIMARIES = np.stack([display_light(p) for p in "CMY"])
SCALE = np.array([1.0, 0.5, 2.0])


def _zeroed(module: torch.nn.Module, bias: float = 0.0) -> None:
    for name, parameter in module.named_parameters():
        torch.nn.init.constant_(parameter, bias if name.endswith("bias") else 0.0)


def test_responses_are_the_integrals_of_reflectance_specular_and_dyes():
    """With the MLPs' outputs pinned, the heads' radiance equals the spectral integrals computed here in numpy."""
    sensitivities = camera_sensitivities()
    responses = PrimaryResponses.from_spectra(PRIMARIES, sensitivities, SCALE)
    heads = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4, num_layers=2, layer_width=8,
                                    options=StructuredHeadOptions(reflectance_basis_size=6, num_dyes=2))
    _zeroed(heads.diffuse)  # every output 0: reflectance sigmoid(0) = 0.5, dye amounts softplus(0) = ln 2
    _zeroed(heads.specular, bias=-30.0)  # no specular (softplus(-30) ≈ 1e-13)
    with torch.no_grad():
        heads.log_gain.copy_(torch.log(torch.tensor([1.0, 2.0, 0.5])))
    out = heads(torch.randn(4, 3, 5), torch.randn(4, 3, 4))
    assert out["radiance"].shape == (4, 3, 3, 3) and out[FLUORESCENCE_AMOUNTS].shape == (4, 3, 2)
    torch.testing.assert_close(out[FLUORESCENCE_AMOUNTS], torch.full((4, 3, 2), float(np.log(2.0))), rtol=1e-6, atol=0)

    light = PRIMARIES * SCALE[:, None]
    camera_light = sensitivities[None] * light[:, None] * WAVELENGTH_STEP_NM  # [C, 3, N]
    white = camera_light.sum(-1)
    diffuse = 0.5 * white / white.max()
    absorption = np.log1p(np.exp(heads.absorption_logits.detach().double().numpy()))
    emission = np.log1p(np.exp(heads.emission_logits.detach().double().numpy()))
    absorbed = absorption @ (light / white.max()).T * WAVELENGTH_STEP_NM  # [J, C]
    emitted = emission @ sensitivities.T * WAVELENGTH_STEP_NM
    emitted /= emitted.sum(-1, keepdims=True)
    fluorescent = np.log(2.0) * np.einsum("jc,jk->ck", absorbed, emitted)
    gain = np.array([1.0, 2.0, 0.5])
    expected = (diffuse + fluorescent) * gain
    np.testing.assert_allclose(out["radiance"][2, 1].detach().double().numpy(), expected, rtol=2e-5, atol=1e-9)
    np.testing.assert_allclose(out[FLUORESCENT_RGB][0, 0].detach().double().numpy(), fluorescent * gain, rtol=2e-5, atol=1e-9)


def test_reflectance_only_heads_and_the_basis():
    responses = PrimaryResponses.from_spectra(PRIMARIES, camera_sensitivities(), np.ones(3))
    heads = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4, options=StructuredHeadOptions(num_dyes=0))
    out = heads(torch.randn(2, 3, 5), torch.randn(2, 3, 4))
    assert set(out) == {"radiance"} and torch.all(out["radiance"] >= 0)
    # 3 polynomials span {1, x, x²}: Jakob & Hanika's sigmoid-quadratic spectra
    polynomial = smooth_basis(3)
    x = np.clip((WAVELENGTHS_NM - 360.0) / 400.0 * 2.0 - 1.0, -1.0, 1.0)
    monomials = np.stack([np.ones_like(x), x, x**2])
    solution, *_ = np.linalg.lstsq(polynomial.T, monomials.T, rcond=None)
    np.testing.assert_allclose(polynomial.T @ solution, monomials.T, atol=1e-12)
    gaussian = smooth_basis(8, "gaussian")
    assert gaussian.shape == (8, len(WAVELENGTHS_NM)) and np.all(gaussian[0] == 1.0)
    assert WAVELENGTHS_NM[np.argmax(gaussian[1])] == 360.0 and WAVELENGTHS_NM[np.argmax(gaussian[-1])] == 760.0
    with pytest.raises(ValueError, match="at least one function, got 0"):
        smooth_basis(0)
    with pytest.raises(ValueError, match="unknown reflectance basis 'fourier'"):
        smooth_basis(3, "fourier")
    dark = np.zeros_like(PRIMARIES)
    with pytest.raises(ValueError, match="the camera sees none of the primaries' light"):
        PrimaryResponses.from_spectra(dark, camera_sensitivities(), np.ones(3))


@pytest.mark.parametrize("backbone", ["nerfacto", "vanilla"])
def test_structured_model_composes_exactly_and_trains(tmp_path, backbone):
    """On both backbones superposition stays exact (rgb = Σ a_c · primary_c for any a), and a few steps stay finite."""
    from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_vanilla_config

    if backbone == "nerfacto":
        pipe = make_pipeline(write_tiny_dataset(tmp_path / "scene"), head_type="structured")
        fields = [pipe.model.field]
    else:
        pipe = make_pipeline(write_tiny_dataset(tmp_path / "scene"), fluonerf_vanilla_config, head_type="structured",
                             num_coarse_samples=8, num_importance_samples=8)
        fields = [pipe.model.field_coarse, pipe.model.field_fine]
    for field in fields:
        assert field.structured_heads is not None and not hasattr(field, "primary_heads")
    optimizer = torch.optim.Adam(pipe.model.parameters(), lr=1e-2)
    pipe.train()
    for step in range(5):
        _, loss_dict, _ = pipe.get_train_loss_dict(step)
        assert "fluorescence_sparsity" in loss_dict
        loss = sum(loss_dict.values())
        assert torch.isfinite(loss)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model = pipe.model.eval()
    camera = pipe.datamanager.eval_dataset.cameras[0:1]
    stack = model.render_primary_images(camera)
    for coeffs in ([0.3, 1.2, 0.7], [1.0, -0.4, 0.2]):
        outputs = model.get_outputs_for_camera(with_coeffs(camera, coeffs))
        torch.testing.assert_close(outputs["rgb_linear"], compose(stack.permute(1, 2, 0, 3), torch.tensor(coeffs)), rtol=1e-5, atol=1e-7)
        assert outputs["fluorescence_linear"].shape == outputs["rgb_linear"].shape


def test_structured_heads_need_primary_spectra(tmp_path):
    def edit(meta):
        del meta["primary_spectra"]
        meta["frames"][-1]["light"] = [0.5, 0.5, 0.5]

    root = write_tiny_dataset(tmp_path / "scene", edit=edit)
    with pytest.raises(FluoNeRFOptionError) as error:
        make_pipeline(root, head_type="structured")
    assert str(error.value) == (
        "--pipeline.model.head-type structured renders each point's reflectance through the primaries' spectra: "
        "the data set gives no 'primary_spectra' (add them, or keep head-type free)"
    )


def test_learned_dyes_are_plotted_and_free_heads_have_none(tmp_path):
    from fluonerf_ns.render.dyes import DyePlotError, learned_dyes, write_dyes
    from fluonerf_ns.spectra.lights import read_spectra_csv

    root = write_tiny_dataset(tmp_path / "scene")
    pipe = make_pipeline(root, head_type="structured", num_dyes=2)
    model = pipe.model.eval()
    dyes = learned_dyes(model, pipe.datamanager.eval_dataset.cameras[0:1])
    assert dyes.absorption.shape == dyes.emission.shape == (2, len(WAVELENGTHS_NM))
    assert np.allclose(dyes.absorption.max(1), 1.0) and np.isclose(dyes.share.sum(), 1.0)
    assert dyes.active.tolist() == [True, True]  # an untrained model: not yet measured
    # the initial dyes: absorption peaks at 380 and 420 nm, emission at 480 and 530 nm
    assert dyes.peaks_nm == [(380.0, 480.0), (420.0, 530.0)]
    csv, png = write_dyes(dyes, tmp_path / "dyes")
    names, spectra = read_spectra_csv(csv)
    assert names == ["dye0_absorption", "dye0_emission", "dye1_absorption", "dye1_emission"]
    np.testing.assert_allclose(spectra[3], dyes.emission[1], atol=1e-6)
    assert png.stat().st_size > 0 and not list((tmp_path / "dyes").glob("*.tmp"))
    # the paper's network: its fine network's dyes
    from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_vanilla_config

    vanilla = make_pipeline(root, fluonerf_vanilla_config, head_type="structured", num_dyes=3, num_coarse_samples=8, num_importance_samples=8)
    with torch.no_grad():  # the two networks' dyes start alike: make the coarse one's differ
        vanilla.model.field_coarse.structured_heads.emission_logits.add_(torch.linspace(0.0, 3.0, len(WAVELENGTHS_NM)))
        fine, coarse = (m.structured_heads.dye_spectra()["emission"].double().numpy() for m in (vanilla.model.field_fine, vanilla.model.field_coarse))
    vanilla_dyes = learned_dyes(vanilla.model.eval())
    assert vanilla_dyes.absorption.shape == (3, len(WAVELENGTHS_NM))
    np.testing.assert_allclose(vanilla_dyes.emission, fine / fine.max(axis=1, keepdims=True), rtol=1e-6)
    assert not np.allclose(vanilla_dyes.emission, coarse / coarse.max(axis=1, keepdims=True), rtol=1e-2)
    with pytest.raises(DyePlotError, match=r"this model learned no dyes: .* \(the model has head_type='free', num_dyes=4\)"):
        learned_dyes(make_pipeline(root).model)


def test_a_dye_training_never_saw_fluoresce_renders_nothing_and_one_it_saw_fades_out_without_it():
    from fluonerf_ns.fields.structured_heads import ACTIVE_DYE_LINEAR, DYE_PEAK_DECAY

    responses = PrimaryResponses.from_spectra(PRIMARIES, camera_sensitivities(), SCALE)
    torch.manual_seed(0)
    heads = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4, options=StructuredHeadOptions(num_dyes=2))
    geo, directions = torch.randn(2, 3, 5), torch.randn(2, 3, 4)
    assert heads.active_dyes().tolist() == [True, True]  # before training measures them
    everything = heads.eval()(geo, directions)
    heads.record_dye_peaks(torch.tensor([2 * ACTIVE_DYE_LINEAR, 0.5 * ACTIVE_DYE_LINEAR]))
    assert heads.active_dyes().tolist() == [True, False]
    one = heads(geo, directions)
    assert torch.count_nonzero(one[FLUORESCENCE_AMOUNTS][..., 1]) == 0 and torch.count_nonzero(one[FLUORESCENCE_AMOUNTS][..., 0]) > 0
    heads.record_dye_peaks(torch.zeros(2))
    heads.record_dye_peaks(torch.zeros(2))
    torch.testing.assert_close(heads.dye_peak_linear[0], torch.tensor(2 * ACTIVE_DYE_LINEAR * DYE_PEAK_DECAY**2))
    heads.record_dye_peaks(torch.tensor([0.0, 0.0]))
    for _ in range(70):  # 0.99^73 < 0.5: the peak has faded below the threshold
        heads.record_dye_peaks(torch.zeros(2))
    assert heads.active_dyes().tolist() == [False, False]
    none = heads(geo, directions)
    assert torch.count_nonzero(none[FLUORESCENT_RGB]) == 0
    # without dyes the radiance is the reflective part: everything's minus its fluorescence
    torch.testing.assert_close(none["radiance"], everything["radiance"] - everything[FLUORESCENT_RGB], rtol=1e-5, atol=1e-6)
    heads.train()
    assert torch.count_nonzero(heads(geo, directions)[FLUORESCENT_RGB]) > 0  # training keeps every dye, so any can come back
    assert "dye_peak_linear" in heads.state_dict()  # a trained model keeps which dyes are active


def test_training_measures_each_dye_s_peak_in_linear_camera_values(tmp_path):
    """The batch's recorded peak of a dye is the largest rendered fluorescence it adds to any pixel."""
    pipe = make_pipeline(write_tiny_dataset(tmp_path / "scene"), head_type="structured", num_dyes=2)
    model = pipe.model
    heads = model.structured_heads_modules()[0]
    ray_bundle, batch = pipe.datamanager.next_train(0)
    model.train()
    outputs = model(copy.deepcopy(ray_bundle))
    coeffs = model.ray_coeffs(ray_bundle)
    measured = heads.dye_peak_linear.clone()
    absorbed, emitted = heads.dye_responses()
    for j in range(2):  # each dye alone, by the formula of the fluorescent term
        amounts = outputs["dye_amounts"].detach()[:, j : j + 1]
        per_primary = amounts[:, :, None] * absorbed[j][None, :, None] * emitted[j][None, None, :] * torch.exp(heads.log_gain)
        linear = compose(model.head_units_to_linear(per_primary), coeffs)  # [R, 3]
        torch.testing.assert_close(measured[j], linear.max() * model.config.display_exposure, rtol=1e-4, atol=0.0)
    assert model.active_dye_count() == int((measured >= 1e-3).sum())


def _fit_heads(heads, target, steps=400):
    """Adam on the heads' radiance for one point against ``target`` [C, 3]; the final squared error."""
    torch.manual_seed(0)
    geo, directions = torch.ones(1, 1, 5), torch.ones(1, 1, 4)
    optimizer = torch.optim.Adam(heads.parameters(), lr=2e-2)
    for _ in range(steps):
        error = ((heads(geo, directions)["radiance"][0, 0] - target) ** 2).sum()
        optimizer.zero_grad()
        error.backward()
        optimizer.step()
    return float(error)


def test_the_residual_starts_at_zero_and_explains_what_the_structure_cannot():
    responses = PrimaryResponses.from_spectra(PRIMARIES, camera_sensitivities(), np.ones(3))
    torch.manual_seed(0)
    plain = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4, options=StructuredHeadOptions(num_dyes=0))
    torch.manual_seed(0)
    with_residual = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4, options=StructuredHeadOptions(num_dyes=0, structured_residual=True))
    geo, directions = torch.randn(3, 2, 5), torch.randn(3, 2, 4)
    out = with_residual(geo, directions)
    torch.testing.assert_close(out["radiance"], plain(geo, directions)["radiance"])  # the same model at the start
    assert torch.count_nonzero(out["residual_rgb"]) == 0
    # a point bright under C and black under M and Y: under M it would reflect the red and blue that Y and C
    # hold, so no reflectance (and no specular, which keeps each light's colour) can make it
    target = torch.tensor(np.stack([responses.camera_light[0].sum(-1) * 0.8, np.zeros(3), np.zeros(3)]), dtype=torch.float32)
    assert _fit_heads(plain, target) > 1e-3
    assert _fit_heads(with_residual, target) < 1e-6


def test_the_residual_is_penalised_on_both_backbones(tmp_path):
    from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_vanilla_config

    root = write_tiny_dataset(tmp_path / "scene")
    for base, extra in ((None, {}), (fluonerf_vanilla_config, {"num_coarse_samples": 8, "num_importance_samples": 8})):
        args = (root,) if base is None else (root, base)
        pipe = make_pipeline(*args, head_type="structured", structured_residual=True, **extra)
        pipe.train()
        _, loss_dict, _ = pipe.get_train_loss_dict(0)
        assert float(loss_dict["residual_penalty"]) == 0.0  # zero at the start: nothing to penalise yet
        if base is None:  # the pixels' error reaches the residual (the vanilla NeRF's density is still 0 at step 0)
            sum(loss_dict.values()).backward()
            grad = pipe.model.field.structured_heads.residual.layers[-1].weight.grad
            assert grad is not None and torch.count_nonzero(grad) > 0


def test_a_spectrum_rendered_directly_equals_its_composition_when_it_lies_in_the_primaries_span(tmp_path):
    """render_spectrum_images lights the learned reflectance, specular and dyes with any spectrum; for a
    combination of the primaries that is, by linearity, the composition of the primary images."""
    from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_vanilla_config

    root = write_tiny_dataset(tmp_path / "scene")
    pipes = [make_pipeline(root, head_type="structured", num_dyes=2),
             make_pipeline(root, fluonerf_vanilla_config, head_type="structured", num_coarse_samples=8, num_importance_samples=8)]
    for pipe in pipes:
        model = pipe.model.eval()
        camera = pipe.datamanager.eval_dataset.cameras[0:1]
        primaries = np.asarray(model.primary_spectra, np.float64)
        coeffs = np.array([[0.3, 1.2, 0.7], [1.0, -0.4, 0.2], [0.0, 0.0, 2.0], [0.5, 0.5, 0.5]])  # 4 lights: two evaluations
        direct = model.render_spectrum_images(camera, coeffs @ primaries)
        stack = model.render_primary_images(camera)
        assert direct.shape == (4, *stack.shape[1:])
        for index, c in enumerate(coeffs):
            composed = compose(stack.permute(1, 2, 0, 3), torch.tensor(c, dtype=torch.float32))
            torch.testing.assert_close(direct[index], composed, rtol=1e-4, atol=1e-6)
        # the heads are lit by their primaries again afterwards
        torch.testing.assert_close(model.render_primary_images(camera), stack)
    with pytest.raises(ValueError, match=r"needs structured heads .* this model has head_type='free'"):
        make_pipeline(root).model.render_spectrum_images(camera, primaries)


def test_the_log_sparsity_penalty_acts_like_l1_on_small_amounts_and_falls_off_on_large_ones():
    """Slope 1 at amount 0 for both penalties; the log-sum penalty's slope is scale / (scale + f), so true
    fluorescence (amounts ≫ scale) is barely shrunk; it never exceeds L1; unknown kinds and scales are refused."""
    from fluonerf_ns.models.radiance_heads import sparsity_penalty

    scale = 0.03
    amounts = torch.tensor([[0.0, 0.01, 0.3], [0.03, 0.8, 0.0]], dtype=torch.float64, requires_grad=True)
    log_penalty = sparsity_penalty(amounts, "log", scale)
    (slope,) = torch.autograd.grad(log_penalty, amounts)
    rays = amounts.shape[0]
    torch.testing.assert_close(slope * rays, scale / (scale + amounts.detach()), rtol=1e-12, atol=0)
    assert slope[0, 0] * rays == pytest.approx(1.0) and slope[0, 2] * rays == pytest.approx(0.0909, abs=1e-4)
    l1 = sparsity_penalty(amounts, "l1", scale)
    (l1_slope,) = torch.autograd.grad(l1, amounts)
    torch.testing.assert_close(l1_slope * rays, torch.ones_like(amounts), rtol=0, atol=0)
    assert l1.item() == pytest.approx(amounts.sum().item() / rays)
    assert 0 < log_penalty.item() < l1.item()
    with pytest.raises(ValueError, match="positive scale"):
        sparsity_penalty(amounts, "log", 0.0)
    with pytest.raises(ValueError, match="unknown fluorescence sparsity 'l2'"):
        sparsity_penalty(amounts, "l2", scale)


def test_a_log_sparsity_penalty_without_a_positive_scale_is_refused_before_training(tmp_path):
    with pytest.raises(FluoNeRFOptionError, match=r"fluorescence-sparsity-scale must be positive for the 'log' sparsity penalty, got 0.0"):
        make_pipeline(write_tiny_dataset(tmp_path / "scene"), head_type="structured", fluorescence_sparsity_scale=0.0)


def test_the_heads_start_matte_with_the_specular_term_at_its_start_fraction_of_white():
    """At MLP output 0 the specular term is exactly ``specular_start`` times a white reflector's response."""
    responses = PrimaryResponses.from_spectra(PRIMARIES, camera_sensitivities(), SCALE)
    outputs = {}
    for start in (0.02, 0.5):
        heads = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4, num_layers=2, layer_width=8,
                                        options=StructuredHeadOptions(num_dyes=0, specular_start=start))
        _zeroed(heads.diffuse)  # reflectance sigmoid(0) = 0.5
        _zeroed(heads.specular)
        outputs[start] = heads(torch.randn(2, 3, 5), torch.randn(2, 3, 4))["radiance"][0, 0].double().detach()
    white = torch.tensor(responses.camera_light.sum(-1), dtype=torch.float64)  # [C, 3], largest value 1
    torch.testing.assert_close(outputs[0.02], (0.5 + 0.02) * white, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(outputs[0.5] - outputs[0.02], 0.48 * white, rtol=1e-6, atol=1e-7)
    with pytest.raises(FluoNeRFOptionError, match=r"specular-start must be positive \(softplus never reaches 0\), got 0.0"):
        StructuredHeadOptions(specular_start=0.0)


def test_a_specular_start_that_is_not_positive_is_refused_before_training(tmp_path):
    with pytest.raises(FluoNeRFOptionError, match=r"specular-start must be positive \(softplus never reaches 0\), got -0.1"):
        make_pipeline(write_tiny_dataset(tmp_path / "scene"), head_type="structured", specular_start=-0.1)


def test_the_demo_passes_model_options_that_ns_train_reads_into_the_model_config(tmp_path):
    import tyro
    from nerfstudio.configs.method_configs import AnnotatedBaseConfigUnion

    from fluonerf_ns.scripts.demo import Demo

    demo = tyro.cli(Demo, args=["--method", "fluonerf-structured-cpu", "--model-options", "specular-start", "0.02"])
    command = demo.train_command(tmp_path / "data", tmp_path / "runs")
    assert command[-2:] == ["--pipeline.model.specular-start", "0.02"]
    config = tyro.cli(AnnotatedBaseConfigUnion, args=command[1:])
    assert config.method_name == "fluonerf-structured-cpu"
    assert config.pipeline.model.specular_start == 0.02
    assert config.pipeline.model.head_type == "structured"
    assert tyro.cli(Demo, args=[]).train_command(tmp_path / "data", tmp_path / "runs")[-1] == "True"  # no options by default


def test_the_dyes_start_absorbing_at_the_peaks_asked_for():
    responses = PrimaryResponses.from_spectra(PRIMARIES, camera_sensitivities(), SCALE)
    for start_nm, spacing_nm, expected_nm in ((380.0, 40.0, [380, 420, 460, 500]), (400.0, 50.0, [400, 450, 500, 550])):
        heads = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4, options=StructuredHeadOptions(
            num_dyes=4, dye_absorption_start_nm=start_nm, dye_absorption_spacing_nm=spacing_nm))
        absorption = heads.dye_spectra()["absorption"].detach().numpy()
        assert WAVELENGTHS_NM[absorption.argmax(axis=1)].tolist() == expected_nm


def test_the_model_config_s_structured_options_reach_the_heads_of_both_backbones(tmp_path):
    """Every structured-head option of the config arrives in the heads, through either field."""
    from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_vanilla_config

    root = write_tiny_dataset(tmp_path / "scene")
    options = dict(reflectance_basis_size=4, reflectance_basis="gaussian", num_dyes=3, dye_absorption_start_nm=400.0,
                   dye_absorption_spacing_nm=50.0, specular_start=0.3, dye_amount_start=0.2, structured_residual=True)
    expected = StructuredHeadOptions(reflectance_basis_size=4, reflectance_basis="gaussian", num_dyes=3, dye_absorption_start_nm=400.0,
                                     dye_absorption_spacing_nm=50.0, specular_start=0.3, dye_amount_start=0.2, structured_residual=True)
    nerfacto = make_pipeline(root, head_type="structured", **options).model
    vanilla = make_pipeline(root, fluonerf_vanilla_config, head_type="structured", num_coarse_samples=8, num_importance_samples=8,
                            **options).model
    for heads in [nerfacto.field.structured_heads, vanilla.field_coarse.structured_heads, vanilla.field_fine.structured_heads]:
        assert heads.options == expected
        assert heads.basis.shape[0] == 4 and heads.num_dyes == 3 and heads.residual is not None
    free = make_pipeline(root, num_dyes=3).model
    assert free.field.structured_heads is None and free.structured_head_options() == StructuredHeadOptions()


def test_a_negative_number_of_dyes_is_refused_before_training(tmp_path):
    with pytest.raises(FluoNeRFOptionError, match=r"num-dyes cannot be negative \(0 is the reflectance-only model\), got -1"):
        make_pipeline(write_tiny_dataset(tmp_path / "scene"), head_type="structured", num_dyes=-1)
    with pytest.raises(FluoNeRFOptionError, match=r"num-dyes cannot be negative \(0 is the reflectance-only model\), got -2"):
        StructuredHeadOptions(num_dyes=-2)


def test_the_dye_amounts_start_where_asked_and_a_start_that_is_not_positive_is_refused(tmp_path):
    """At MLP output 0 every dye's amount is exactly ``dye_amount_start`` (the default ln 2 = softplus(0) adds nothing)."""
    responses = PrimaryResponses.from_spectra(PRIMARIES, camera_sensitivities(), SCALE)
    for start in (0.1, float(np.log(2.0))):
        heads = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4, options=StructuredHeadOptions(num_dyes=3, dye_amount_start=start))
        _zeroed(heads.diffuse)
        amounts = heads(torch.randn(2, 3, 5), torch.randn(2, 3, 4))[FLUORESCENCE_AMOUNTS].double().detach()
        torch.testing.assert_close(amounts, torch.full((2, 3, 3), start, dtype=torch.float64), rtol=1e-6, atol=1e-7)
    assert StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4).amount_offset == 0.0
    with pytest.raises(FluoNeRFOptionError, match=r"dye-amount-start must be positive \(softplus never reaches 0\), got 0.0"):
        StructuredHeadOptions(dye_amount_start=0.0)
    with pytest.raises(FluoNeRFOptionError, match=r"dye-amount-start must be positive \(softplus never reaches 0\), got -1.0"):
        make_pipeline(write_tiny_dataset(tmp_path / "scene"), head_type="structured", dye_amount_start=-1.0)


def test_the_render_is_linear_in_the_gain():
    responses = PrimaryResponses.from_spectra(PRIMARIES, camera_sensitivities(), SCALE)
    geo, directions = torch.randn(2, 3, 5), torch.randn(2, 3, 4)
    torch.manual_seed(0)
    heads = StructuredRadianceHeads(responses, geo_dim=5, direction_dim=4)
    start = heads(geo, directions)["radiance"].detach()
    assert torch.count_nonzero(start) == start.numel()
    with torch.no_grad():
        heads.log_gain.add_(torch.log(torch.tensor([0.25, 0.5, 2.0])))
    torch.testing.assert_close(heads(geo, directions)["radiance"].detach(), start * torch.tensor([0.25, 0.5, 2.0]), rtol=1e-6, atol=0.0)


@pytest.mark.parametrize("backbone", ["fluonerf", "vanilla"])
def test_the_gain_starts_on_the_data_s_scale_at_the_first_iteration_only(tmp_path, backbone):
    """Before the first step the batch's mean prediction equals its mean pixel in every channel, and the
    loss is that of a forward pass with the new gain; a resumed run (first step > 0) keeps its gain."""
    from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_cpu_config, fluonerf_vanilla_config
    from fluonerf_ns.models.radiance_heads import sparsity_penalty

    options = {} if backbone == "fluonerf" else {"num_coarse_samples": 8, "num_importance_samples": 8}
    base = fluonerf_cpu_config if backbone == "fluonerf" else fluonerf_vanilla_config
    pipe = make_pipeline(write_tiny_dataset(tmp_path / "scene"), base, head_type="structured", **options)
    model = pipe.model
    ray_bundle, batch = pipe.datamanager.next_train(0)
    gains = [module.log_gain.detach().clone() for module in model.structured_heads_modules()]
    _run_callbacks(pipe, 5)  # a resumed run: nothing changes
    _warmup_step(pipe, 5, ray_bundle, batch)
    for module, gain in zip(model.structured_heads_modules(), gains):
        torch.testing.assert_close(module.log_gain.detach(), gain, rtol=0.0, atol=0.0)
    torch.manual_seed(0)
    before = model(copy.deepcopy(ray_bundle))["rgb_linear"].detach()
    _run_callbacks(pipe, 0)
    torch.manual_seed(0)
    outputs = model(copy.deepcopy(ray_bundle))
    loss_dict = model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch))
    pixels = batch["image"][..., :3].to(before)
    ratio = pixels.mean(0) / before.mean(0)
    assert float((ratio - 1.0).abs().max()) > 0.5  # the heads do not start on the images' scale
    torch.testing.assert_close(outputs["rgb_linear"].mean(0), pixels.mean(0), rtol=1e-5, atol=0.0)
    torch.manual_seed(0)
    again = model(copy.deepcopy(ray_bundle))["rgb_linear"].detach()  # the same rays with the new gain
    torch.testing.assert_close(again, outputs["rgb_linear"].detach(), rtol=1e-5, atol=1e-7)
    for module, gain in zip(model.structured_heads_modules(), gains):
        torch.testing.assert_close(module.log_gain.detach(), gain + torch.log(ratio), rtol=1e-5, atol=1e-6)
    # the sparsity penalty reads the amounts in image units, so the new gain does not change what it weighs
    gain = torch.stack([torch.exp(m.log_gain.detach()).mean() for m in model.structured_heads_modules()]).mean()
    config = model.config
    expected = config.fluorescence_sparsity_mult * sparsity_penalty(outputs["dye_amounts"] * gain, config.fluorescence_sparsity, config.fluorescence_sparsity_scale)
    torch.testing.assert_close(loss_dict["fluorescence_sparsity"], expected, rtol=1e-6, atol=0.0)
    assert float(gain) < 0.9 * float(torch.exp(gains[0]).mean()) or float(gain) > 1.1 * float(torch.exp(gains[0]).mean())
    model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch))  # acts once
    torch.testing.assert_close(model.structured_heads_modules()[0].log_gain.detach(), gains[0] + torch.log(ratio), rtol=1e-5, atol=1e-6)


def _run_callbacks(pipe, step):
    """The model's callbacks before a training iteration (they keep the step)."""
    from nerfstudio.engine.callbacks import TrainingCallbackAttributes, TrainingCallbackLocation

    attributes = TrainingCallbackAttributes(optimizers=None, grad_scaler=None, pipeline=pipe, trainer=None)
    for callback in pipe.model.get_training_callbacks(attributes):
        callback.run_callback_at_location(step, location=TrainingCallbackLocation.BEFORE_TRAIN_ITERATION)


def _warmup_step(pipe, step, ray_bundle=None, batch=None):
    """One training iteration's loss dict at ``step`` (of the given rays, or the next batch)."""
    _run_callbacks(pipe, step)
    if ray_bundle is None:
        ray_bundle, batch = pipe.datamanager.next_train(step)
    torch.manual_seed(step)  # the proposal sampler's jitter
    outputs = pipe.model(copy.deepcopy(ray_bundle))
    return pipe.model.get_loss_dict(outputs, batch, pipe.model.get_metrics_dict(outputs, batch))


def test_the_geometry_warmup_is_the_free_heads_model_on_the_shared_density_for_its_iterations_only(tmp_path):
    """During the warm-up its loss is the rgb loss of a free-heads model with the same density and heads (the
    same rays and samples, to float precision), and its gradient reaches the density; after it, and in
    evaluation, the heads are not run; a checkpoint with them loads into a fresh model."""
    from fluonerf_ns.models.radiance_heads import GEOMETRY_WARMUP_LOSS, WARMUP_RGB_LINEAR

    root = write_tiny_dataset(tmp_path / "scene")
    warm = make_pipeline(root, head_type="structured", geometry_warmup_iterations=2)
    free = make_pipeline(root)
    assert warm.model.field.warmup_heads is not None and make_pipeline(root, head_type="structured").model.field.warmup_heads is None
    shared = {key.replace("field.warmup_heads.", "field.primary_heads."): value for key, value in warm.model.state_dict().items()
              if not key.startswith("field.structured_heads.")}
    free.model.load_state_dict({**free.model.state_dict(), **shared})
    warm.train(), free.train()
    ray_bundle, batch = warm.datamanager.next_train(0)
    loss_dict = _warmup_step(warm, 0, ray_bundle, batch)
    torch.testing.assert_close(loss_dict[GEOMETRY_WARMUP_LOSS], _warmup_step(free, 0, ray_bundle, batch)["rgb_loss"], rtol=1e-6, atol=0.0)
    warm.model.zero_grad()
    loss_dict[GEOMETRY_WARMUP_LOSS].backward()
    for module in (warm.model.field.warmup_heads, warm.model.field.mlp_base):
        assert any(p.grad is not None and torch.count_nonzero(p.grad) > 0 for p in module.parameters())
    warm.eval()  # still within the warm-up's iterations: evaluation does not run its heads
    assert not any(key.startswith(WARMUP_RGB_LINEAR) for key in warm.model(copy.deepcopy(ray_bundle)))
    warm.train()
    assert GEOMETRY_WARMUP_LOSS in _warmup_step(warm, 1) and GEOMETRY_WARMUP_LOSS not in _warmup_step(warm, 2)
    warm.model.zero_grad()
    sum(_warmup_step(warm, 3).values()).backward()
    assert all(p.grad is None for p in warm.model.field.warmup_heads.parameters())
    with torch.no_grad():  # a trained head differs from a fresh one
        warm.model.field.warmup_heads.heads[0].layers[0].weight.add_(1.0)
    fresh = make_pipeline(root, head_type="structured", geometry_warmup_iterations=2)
    fresh.model.load_state_dict(warm.model.state_dict(), strict=True)
    torch.testing.assert_close(fresh.model.field.warmup_heads.heads[0].layers[0].weight, warm.model.field.warmup_heads.heads[0].layers[0].weight)


def test_the_vanilla_backbone_warms_up_both_networks(tmp_path):
    """Both networks get warm-up heads; the warm-up loss is the sum over the coarse and the fine render."""
    from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_vanilla_config
    from fluonerf_ns.models.radiance_heads import GEOMETRY_WARMUP_LOSS, WARMUP_RGB_LINEAR

    pipe = make_pipeline(write_tiny_dataset(tmp_path / "scene"), fluonerf_vanilla_config, head_type="structured",
                         geometry_warmup_iterations=1, num_coarse_samples=8, num_importance_samples=8)
    pipe.train()
    ray_bundle, batch = pipe.datamanager.next_train(0)
    _run_callbacks(pipe, 0)
    outputs = pipe.model(ray_bundle)
    assert {WARMUP_RGB_LINEAR, WARMUP_RGB_LINEAR + "_coarse"} <= set(outputs)
    loss_dict = pipe.model.get_loss_dict(outputs, batch)
    expected = pipe.model.rgb_loss(outputs, batch, WARMUP_RGB_LINEAR) + pipe.model.rgb_loss(outputs, batch, WARMUP_RGB_LINEAR + "_coarse")
    torch.testing.assert_close(loss_dict[GEOMETRY_WARMUP_LOSS], expected, rtol=0.0, atol=0.0)
    pipe.model.zero_grad()
    loss_dict[GEOMETRY_WARMUP_LOSS].backward()
    # the coarse network's heads learn from it (the fine network's ReLU density is still 0 at this seed's start)
    assert any(p.grad is not None and torch.count_nonzero(p.grad) > 0 for p in pipe.model.field_coarse.warmup_heads.parameters())
    assert pipe.model.field_fine.warmup_heads is not None
    assert GEOMETRY_WARMUP_LOSS not in _warmup_step(pipe, 1)
    pipe.eval()  # neither network runs its warm-up heads in evaluation
    assert not any(key.startswith(WARMUP_RGB_LINEAR) for key in pipe.model(copy.deepcopy(ray_bundle)))


def test_a_geometry_warmup_without_structured_heads_or_below_zero_is_refused_before_training(tmp_path):
    root = write_tiny_dataset(tmp_path / "scene")
    with pytest.raises(FluoNeRFOptionError, match=r"geometry-warmup-iterations warms up the geometry of structured heads with free ones: "
                                                r"head-type 'free' has no structured heads"):
        make_pipeline(root, geometry_warmup_iterations=100)
    with pytest.raises(FluoNeRFOptionError, match=r"geometry-warmup-iterations cannot be negative \(0 is off\), got -5"):
        make_pipeline(root, head_type="structured", geometry_warmup_iterations=-5)



def test_rendering_a_spectrum_in_one_thread_never_changes_what_another_renders(tmp_path):
    """``render_spectrum_images`` lights the structured heads by other spectra for its own renders only: while
    one thread renders under changing spectra, another renders the primaries (as the viewer does), many
    times, and every image of each is exactly one of the images rendered alone."""
    import threading

    root = write_tiny_dataset(tmp_path / "scene")
    pipe = make_pipeline(root, head_type="structured", num_dyes=2)
    model = pipe.model.eval()
    camera = pipe.datamanager.eval_dataset.cameras[0:1]
    primaries = np.asarray(model.primary_spectra, np.float64)
    lights = [np.array([[0.3, 1.2, 0.7], [1.0, 0.0, 0.2], [0.0, 0.0, 2.0]]) @ primaries,
              np.stack([display_light(p) for p in "RGB"])]
    alone_primaries = model.render_primary_images(camera)
    alone = [model.render_spectrum_images(camera, spectra) for spectra in lights]
    assert not torch.equal(alone[0], alone[1]) and not torch.equal(alone[1], alone_primaries)
    rounds, failures, seen = 40, [], {"primaries": 0, "spectra": 0}

    def primaries_thread() -> None:
        for _ in range(rounds):
            image = model.render_primary_images(camera)
            seen["primaries"] += 1
            if not torch.equal(image, alone_primaries):
                failures.append("the primaries rendered under another thread's spectra")

    def spectra_thread() -> None:
        for index in range(rounds):
            image = model.render_spectrum_images(camera, lights[index % 2])
            seen["spectra"] += 1
            if not torch.equal(image, alone[index % 2]):
                failures.append(f"spectra {index % 2} rendered as something else")

    threads = [threading.Thread(target=primaries_thread), threading.Thread(target=spectra_thread)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert seen == {"primaries": rounds, "spectra": rounds} and not failures, (seen, failures[:3])
    torch.testing.assert_close(model.render_primary_images(camera), alone_primaries, rtol=0, atol=0)
