"""The radiance heads of both FluoNeRF models: free heads (the paper's), structured heads, or any
other entry of ``fields/head_types.py``'s ``HEAD_TYPES``.

Both backbones, nerfacto's (``models/fluonerf.py``) and NeRF's (``models/fluonerf_vanilla.py``), mix
in ``RadianceHeadsConfig`` and ``RadianceHeadsMixin``: the options, the head choice their fields are
built with (``head_choice``), one rendering of a field's head outputs (``render_heads``), the
outputs of the structured heads' fluorescent term and its sparsity penalty.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Dict, List, Literal, Optional, Tuple

import numpy as np
import torch
from torch import nn

from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackLocation

from fluonerf_ns.fields.head_types import HeadChoice, HeadTypeName, head_type
from fluonerf_ns.fields.ray_metadata import DENSITY, PRIMARY_RGB, WARMUP_RGB, with_active_primaries, with_warmup
from fluonerf_ns.fields.structured_heads import (
    DYE_ABSORPTION_SPACING_NM,
    DYE_ABSORPTION_START_NM,
    DYE_AMOUNT_START,
    FLUORESCENCE_AMOUNTS,
    FLUORESCENT_RGB,
    NUM_DYES,
    RESIDUAL_RGB,
    SPECULAR_START,
    PrimaryResponses,
    StructuredHeadOptions,
    StructuredRadianceHeads,
)
from fluonerf_ns.lights.compose import compose
from fluonerf_ns.lights.errors import FluoNeRFOptionError
from fluonerf_ns.lights.names import DYE_AMOUNTS, FLUORESCENCE, FLUORESCENCE_LINEAR, FLUORESCENT_STACK
from fluonerf_ns.models.lighting import LightingMixin
from fluonerf_ns.models.superposition import BackgroundColor, render_primaries


@dataclass
class RadianceHeadsConfig:
    """How a FluoNeRF model turns a point's features into its C per-primary colours (mixed into both model configs)."""

    head_type: HeadTypeName = "free"
    """A head type of fields/head_types.py. 'free': one RGB head per primary (the paper's form). 'structured': one spectral reflectance per point seen through the data set's primary spectra and camera, a specular term and a few learned dyes (needs primary_spectra; docs/structured_heads.md)."""
    reflectance_basis_size: int = 3
    """Structured heads: smooth basis functions of each point's spectral reflectance, sigmoid(Σ β_b φ_b) (3 polynomials: Jakob & Hanika's sigmoid-quadratic spectra)."""
    reflectance_basis: Literal["polynomial", "gaussian"] = "polynomial"
    """Structured heads: Legendre polynomials over 360-760 nm, or a constant plus Gaussian bumps."""
    num_dyes: int = NUM_DYES
    """Structured heads: scene-wide fluorescent dyes with learned absorption and emission spectra (0: reflectance only, the wavelength-preserving model of NeRD-like relighting)."""
    fluorescence_sparsity_mult: float = 1e-3
    """Structured heads: weight of the sparsity penalty on the rendered dye amounts times the gain (fluorescence lives in few places): its slope at amount 0."""
    fluorescence_sparsity: Literal["log", "l1"] = "log"
    """Structured heads: the sparsity penalty on the rendered dye amounts: 'log' (mult · scale · Σ_j log(1 + f_j / scale): as strong as L1 below the scale, weaker above it) or 'l1' (mult · Σ_j f_j)."""
    fluorescence_sparsity_scale: float = 0.03
    """Structured heads, 'log' sparsity: the dye amount (in image units: times the gain) above which the penalty weakens."""
    dye_absorption_start_nm: float = DYE_ABSORPTION_START_NM
    """Structured heads: the first dye's starting absorption peak (broad, 40 nm); the others follow every dye_absorption_spacing_nm."""
    dye_absorption_spacing_nm: float = DYE_ABSORPTION_SPACING_NM
    """Structured heads: the spacing of the dyes' starting absorption peaks (the default 4 dyes start at 380, 420, 460 and 500 nm)."""
    specular_start: float = SPECULAR_START
    """Structured heads: the specular term at the start, as a fraction of a white reflector's response (> 0; ln 2 = softplus(0))."""
    dye_amount_start: float = DYE_AMOUNT_START
    """Structured heads: each dye's amount at the start (> 0; ln 2 = softplus(0), so every point starts with every dye)."""
    structured_residual: bool = False
    """Structured heads: add a per-primary residual (signed, from 0) for what the structure cannot explain: primaries from different directions, inter-reflection."""
    residual_penalty_mult: float = 1e-2
    """Structured heads with a residual: weight of the L1 penalty on the rendered residual (it takes over only where it must)."""
    geometry_warmup_iterations: int = 0
    """Structured heads: for this many first iterations, free per-primary heads train beside them on the same density, their squared error added to the loss, so that the geometry is shaped first (0: off)."""


GEOMETRY_WARMUP_LOSS = "geometry_warmup_rgb_loss"
"""Loss-dict entry during the geometry warm-up: the squared error of its free heads' render(s)."""
WARMUP_RGB_LINEAR = "warmup_rgb_linear"
"""Training output during the geometry warm-up: the free heads' render composed with the ray's light [R, 3]."""


def sparsity_penalty(amounts: torch.Tensor, kind: str, scale: float) -> torch.Tensor:
    """Mean over rays of the sparsity penalty of the rendered dye amounts [R, J] (≥ 0), slope 1 at amount 0:
    'l1' Σ_j f_j; 'log' scale · Σ_j log(1 + f_j / scale), whose slope scale / (scale + f) falls off above ``scale``."""
    if kind == "l1":
        return amounts.sum(-1).mean()
    if kind == "log":
        if scale <= 0:
            raise ValueError(f"the log sparsity penalty needs a positive scale, got {scale}")
        return (scale * torch.log1p(amounts / scale)).sum(-1).mean()
    raise ValueError(f"unknown fluorescence sparsity {kind!r}: 'log' or 'l1'")


class RadianceHeadsMixin(LightingMixin):
    """Mixed into a FluoNeRF model: the lighting (``LightingMixin``) and the heads, which read its spectra and scales."""

    _warmup_step: int = 0
    """The training step, kept by ``geometry_warmup_callbacks`` (0 before training starts)."""
    _gain_to_data_scale: bool = False
    """Set before the first training iteration (``gain_start_callbacks``): ``gain_on_data_scale`` then acts once."""

    def primary_responses(self) -> Optional[PrimaryResponses]:
        """The primaries and camera for head types built from them (None for the others, such as free heads)."""
        if not head_type(self.config.head_type).needs_spectra:
            return None
        if self.primary_spectra is None:
            raise FluoNeRFOptionError(
                "--pipeline.model.head-type structured renders each point's reflectance through the primaries' spectra: "
                "the data set gives no 'primary_spectra' (add them, or keep head-type free)"
            )
        return PrimaryResponses.from_spectra(
            np.asarray(self.primary_spectra, np.float64),
            self.light_context.camera_sensitivities(),
            self.coeff_scale.cpu().numpy(),
        )

    def head_choice(self) -> HeadChoice:
        """The heads both fields are built with (``fields/head_types.py``); options that cannot work are refused
        here, before any training, with the option's CLI name (the heads' own in ``StructuredHeadOptions``)."""
        config = self.config
        if config.head_type == "structured":
            if config.geometry_warmup_iterations < 0:
                raise FluoNeRFOptionError(f"--pipeline.model.geometry-warmup-iterations cannot be negative (0 is off), got {config.geometry_warmup_iterations}")
            if config.fluorescence_sparsity == "log" and not config.fluorescence_sparsity_scale > 0:
                raise FluoNeRFOptionError(
                    f"--pipeline.model.fluorescence-sparsity-scale must be positive for the 'log' sparsity penalty, "
                    f"got {config.fluorescence_sparsity_scale}"
                )
        elif config.geometry_warmup_iterations:
            raise FluoNeRFOptionError(
                "--pipeline.model.geometry-warmup-iterations warms up the geometry of structured heads with free ones: "
                f"head-type {config.head_type!r} has no structured heads (use head-type structured, or leave it 0)"
            )
        warmup = config.head_type == "structured" and config.geometry_warmup_iterations > 0
        return HeadChoice(config.head_type, self.primary_responses(), self.structured_head_options(), warmup)

    def structured_head_options(self) -> StructuredHeadOptions:
        """The config's structured-head options, as the heads take them (defaults for free heads, which ignore them)."""
        config = self.config
        if config.head_type != "structured":
            return StructuredHeadOptions()
        return StructuredHeadOptions.of(config)

    def geometry_warmup_callbacks(self) -> List[TrainingCallback]:
        """A callback that keeps the training step, for the geometry warm-up to end at (none without a warm-up)."""
        if not self.config.geometry_warmup_iterations:
            return []

        def set_step(step: int) -> None:
            self._warmup_step = step

        return [TrainingCallback([TrainingCallbackLocation.BEFORE_TRAIN_ITERATION], set_step, update_every_num_iters=1)]

    def gain_start_callbacks(self) -> List[TrainingCallback]:
        """Before the first training iteration (not on a resumed run), arm ``gain_on_data_scale``
        (structured heads only: free heads have no gain)."""
        if not self.structured_heads_modules():
            return []

        def arm(step: int) -> None:
            self._gain_to_data_scale = True

        return [TrainingCallback([TrainingCallbackLocation.BEFORE_TRAIN_ITERATION], arm, iters=(0,))]

    def gain_on_data_scale(self, outputs: Dict[str, torch.Tensor], batch: Dict[str, torch.Tensor]) -> None:
        """Once, at the first training iteration: scale every structured head's gain, per camera channel,
        so that the batch's mean prediction equals its mean pixel, and the batch's renders with it.

        A structured head starts at about ten times the images' brightness (a mid-grey reflectance, a
        specular term and every dye); the first steps then removed that excess through the geometry
        as much as through the colours, and at some seeds the surfaces never came back
        (docs/structured_heads.md). Every render ``rgb_linear*`` is linear in its heads' gain, so
        scaling it by the same ratio gives exactly the forward pass with the new gain."""
        if not (self.training and self._gain_to_data_scale):
            return
        self._gain_to_data_scale = False
        predicted = outputs["rgb_linear"].detach()
        pixels = batch["image"][..., :3].to(predicted)
        ratio = pixels.mean(0).clamp_min(1e-6) / predicted.mean(0).clamp_min(1e-6)
        with torch.no_grad():
            for module in self.structured_heads_modules():
                module.log_gain.add_(torch.log(ratio))
        for key in [k for k in outputs if k.startswith("rgb_linear")]:
            outputs[key] = outputs[key] * ratio

    def in_geometry_warmup(self) -> bool:
        """Whether this training iteration also trains the warm-up's free heads."""
        return self.training and self._warmup_step < self.config.geometry_warmup_iterations

    def run_field(self, field: nn.Module, ray_samples, active: Optional[torch.Tensor]) -> Dict[str, torch.Tensor]:
        """The field's outputs on ``ray_samples``: only the heads each ray needs (``active``), and during the
        geometry warm-up also its warm-up heads."""
        return field(with_warmup(with_active_primaries(ray_samples, active), self.in_geometry_warmup()))

    def render_heads(self, field_outputs: Dict[str, torch.Tensor], ray_samples,
                     coeffs: torch.Tensor) -> Tuple[Dict[str, torch.Tensor], torch.Tensor]:
        """(outputs, weights) of one field evaluation: the primaries rendered and composed with the rays'
        light (``lighting_outputs``), the dyes' and residual's outputs, the warm-up's render."""
        background_color = self.config.background_color
        weights = ray_samples.get_weights(field_outputs[DENSITY])
        primary_images = render_primaries(field_outputs[PRIMARY_RGB], weights, background_color)
        outputs = self.lighting_outputs(primary_images, coeffs)
        outputs.update(self.dye_outputs(field_outputs, weights, coeffs, background_color))
        outputs.update(self.geometry_warmup_outputs(field_outputs, weights, coeffs, background_color))
        return outputs, weights

    def geometry_warmup_outputs(self, field_outputs: Dict[str, torch.Tensor], weights: torch.Tensor, coeffs: torch.Tensor,
                                background_color: BackgroundColor) -> Dict[str, torch.Tensor]:
        """The warm-up's free heads rendered and composed with the rays' light, when the field ran them."""
        if WARMUP_RGB not in field_outputs:
            return {}
        images = render_primaries(field_outputs[WARMUP_RGB], weights, background_color)
        return {WARMUP_RGB_LINEAR: compose(self.head_units_to_linear(images), coeffs)}

    def structured_heads_modules(self) -> List[StructuredRadianceHeads]:
        """The model's structured heads (the vanilla backbone has two: coarse and fine)."""
        return [m for m in self.modules() if isinstance(m, StructuredRadianceHeads)]

    @torch.no_grad()
    def render_spectrum_images(self, camera, spectra: np.ndarray) -> torch.Tensor:
        """Linear images of one camera under each light spectrum [K, N] (the data set's units, on the
        spectral grid), [K, H, W, 3], rendered from the learned reflectance, specular term and dyes:
        no fit onto the primaries, so lights outside their span are not approximated. Structured
        heads only (free heads know nothing but their primaries). C spectra per field evaluation."""
        heads = self.structured_heads_modules()
        if not heads:
            raise ValueError(
                f"rendering a light's spectrum directly needs structured heads (head_type='structured'); this model has "
                f"head_type={self.config.head_type!r}: compose its primaries with the light's fitted coefficients instead"
            )
        spectra = np.atleast_2d(np.asarray(spectra, np.float64))
        count = self.num_primaries
        scale = self.coeff_scale.cpu().numpy().astype(np.float64)
        images = []
        for start in range(0, len(spectra), count):
            chunk = spectra[start : start + count]
            padded = np.zeros((count, spectra.shape[1]))
            padded[: len(chunk)] = chunk
            # each head renders at its primary's coefficient scale, which the lighting divides out again
            with contextlib.ExitStack() as stack:
                for module in heads:
                    stack.enter_context(module.lit_by(padded * scale[:, None]))
                images.append(self.render_primary_images(camera)[: len(chunk)])
        return torch.cat(images, dim=0)

    def fluorescence_outputs(self, fluorescent_primaries: torch.Tensor, coeffs: torch.Tensor) -> Dict[str, torch.Tensor]:
        """The learned fluorescent part of the image under the rays' light (linear and displayed)."""
        primaries = self.head_units_to_linear(fluorescent_primaries)
        linear = compose(primaries, coeffs)
        outputs = {FLUORESCENCE_LINEAR: linear, FLUORESCENCE: self.encode_for_display(linear, coeffs)}
        if self._return_primary_stack:  # the viewer's panel recomposes the physical fluorescence view from it
            outputs[FLUORESCENT_STACK] = primaries.reshape(primaries.shape[0], -1)
        return outputs

    def dye_outputs(self, field_outputs: Dict[str, torch.Tensor], weights: torch.Tensor, coeffs: torch.Tensor,
                    background_color: BackgroundColor) -> Dict[str, torch.Tensor]:
        """With dyes: the rendered dye amounts (for the penalty) and, in evaluation, the fluorescent image;
        with a residual, its rendered size per ray (for its penalty)."""
        outputs: Dict[str, torch.Tensor] = {}
        if RESIDUAL_RGB in field_outputs and self.training:
            rendered = torch.sum(weights[..., None] * field_outputs[RESIDUAL_RGB], dim=-3)  # [R, C, 3]
            outputs[RESIDUAL_RGB] = rendered.abs().sum((-1, -2))
        if FLUORESCENCE_AMOUNTS not in field_outputs:
            return outputs
        outputs[DYE_AMOUNTS] = torch.sum(weights * field_outputs[FLUORESCENCE_AMOUNTS], dim=-2)
        if self.training:
            self.record_dye_peaks(outputs[DYE_AMOUNTS].detach(), coeffs)
        if not self.training:
            fluorescent = render_primaries(field_outputs[FLUORESCENT_RGB], weights, background_color)
            outputs.update(self.fluorescence_outputs(fluorescent, coeffs))
        return outputs

    @torch.no_grad()
    def record_dye_peaks(self, amounts: torch.Tensor, coeffs: torch.Tensor) -> None:
        """Each dye's strongest fluorescence in this training batch (rendered amounts [R, J] under the rays'
        light [R, C], as linear camera values after the display exposure) into the heads' decaying peaks,
        which say which dyes are active (``StructuredRadianceHeads.active_dyes``). The vanilla backbone's
        coarse and fine heads both take the batch's peaks."""
        for module in self.structured_heads_modules():
            absorbed, emitted = module.dye_responses()
            light = (coeffs / self.coeff_scale.to(coeffs)) @ absorbed.T.to(coeffs)  # [R, J]
            gain = torch.exp(module.log_gain).to(coeffs)
            linear = (amounts * light)[..., None] * emitted.to(coeffs) * gain * self.config.display_exposure  # [R, J, 3]
            module.record_dye_peaks(linear.amax(dim=(0, 2)))

    def active_dye_count(self) -> int:
        """How many of the learned dyes are active (0: the scene shows no fluorescence the model needs)."""
        modules = self.structured_heads_modules()
        return int(modules[-1].active_dyes().sum()) if modules and modules[-1].num_dyes else 0

    def add_structured_penalties(self, outputs: Dict[str, torch.Tensor], loss_dict: Dict[str, torch.Tensor],
                                 batch: Dict[str, torch.Tensor]) -> None:
        """The L1 penalties of the structured heads: on the rendered dye amounts (fluorescence lives in few
        places) and on the rendered residual (it takes over only where the structure fails); during the
        geometry warm-up, the squared error of its free heads' render(s) against ``batch``."""
        warmups = [key for key in outputs if key.startswith(WARMUP_RGB_LINEAR)]  # the vanilla backbone's coarse one too
        if warmups:
            loss_dict[GEOMETRY_WARMUP_LOSS] = sum(self.rgb_loss(outputs, batch, key) for key in warmups)
        if DYE_AMOUNTS in outputs and self.config.fluorescence_sparsity_mult > 0:
            # on the amounts in image units (times the gain, held fixed): the gain starts on the data's scale
            # (gain_on_data_scale), which would otherwise change what the penalty's weight and scale mean
            gain = torch.stack([torch.exp(m.log_gain.detach()).mean() for m in self.structured_heads_modules()]).mean()
            loss_dict["fluorescence_sparsity"] = self.config.fluorescence_sparsity_mult * sparsity_penalty(
                outputs[DYE_AMOUNTS] * gain, self.config.fluorescence_sparsity, self.config.fluorescence_sparsity_scale
            )
        if RESIDUAL_RGB in outputs and self.config.residual_penalty_mult > 0:
            loss_dict["residual_penalty"] = self.config.residual_penalty_mult * outputs[RESIDUAL_RGB].mean()
