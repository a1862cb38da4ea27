"""A physically structured radiance head: one spectral reflectance per point, seen through every primary.

For a point with spectral reflectance R(λ), the camera's response k under primary c (a light of
spectrum L_c, camera sensitivity S_k) is ∫ R(λ) S_k(λ) L_c(λ) dλ. With the primaries' spectra and
the camera known (both are in the data set), the C responses of a reflective point follow from ONE
reflectance, so every image teaches it, whatever primary lit it. Three terms, each linear in the
light (superposition, head skipping and the viewer's recomposition stay exact):

- diffuse reflection: R(λ) = sigmoid(Σ_b β_b φ_b(λ)) with B smooth basis functions φ_b (bounded in
  [0, 1]; with a quadratic polynomial this is Jakob & Hanika's smooth spectra), per point from the
  density's features;
- specular reflection: s(x, d) ≥ 0, view-dependent, keeping each light's own colour (the response
  of a white reflector under that primary);
- fluorescence: a few scene-wide dyes (a scene holds a handful) with learned non-negative absorption
  a_j(λ) and emission e_j(λ) spectra, and per-point amounts f_j(x) ≥ 0 (kept sparse by the model's
  penalty): response f_j · (∫ a_j L_c) · (∫ e_j S_k).

Where the structure does not hold (primaries from different directions, inter-reflection, a
material the basis cannot reach), an optional per-primary residual r_c(x, d) (signed, starting at 0,
kept small by the model's L1 penalty) adds what the terms above cannot explain; it is linear in the
light as well.

A learned gain per camera channel absorbs the data set's exposure and any mismatch of the camera's
overall channel scale. The output has the free heads' form: radiance [R, S, C, 3] in head units
(the image under primary c at its coefficient scale).
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass, fields
from typing import Dict, Iterator, NamedTuple, Optional, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from nerfstudio.field_components.mlp import MLP

from fluonerf_ns.lights.errors import FluoNeRFOptionError
from fluonerf_ns.spectra.grid import WAVELENGTH_STEP_NM, WAVELENGTHS_NM

#: field outputs of the structured head beside the radiance
FLUORESCENCE_AMOUNTS = "fluorescence_amounts"
"""[R, S, J] per-point dye amounts (for the sparsity penalty)."""
FLUORESCENT_RGB = "fluorescent_rgb"
"""[R, S, C, 3] the fluorescent part of the radiance (the viewer's fluorescence view)."""
RESIDUAL_RGB = "residual_rgb"
"""[R, S, C, 3] the per-primary residual (for its penalty)."""
#: the residual MLP's output is scaled by this: Adam moves every weight by about the learning rate per
#: step whatever its gradient, and at full scale the zero-started residual turned into noise everywhere
#: (pumpkin, 500 iterations: 18.1 dB against 26.3 without it; at 0.1: 25.5 dB)
RESIDUAL_OUTPUT_SCALE = 0.1
#: the specular term at MLP output 0, as a fraction of a white reflector's response: softplus(0) = ln 2
SPECULAR_START = float(np.log(2.0))
#: each dye's amount at MLP output 0: softplus(0) = ln 2
DYE_AMOUNT_START = float(np.log(2.0))
#: scene-wide dyes (a scene holds a handful)
NUM_DYES = 4
#: a dye is active while its fluorescence, at its strongest pixel of recent training batches, reaches this
#: linear camera value (after the display exposure): about a quarter of an 8-bit sRGB step at mid-grey
ACTIVE_DYE_LINEAR = 1e-3
#: each training step keeps this fraction of a dye's peak (the peak then fades by 1/e in 100 steps without it)
DYE_PEAK_DECAY = 0.99
#: the dyes' starting absorption peaks: DYE_ABSORPTION_START_NM + j · DYE_ABSORPTION_SPACING_NM (380-500 nm for 4 dyes)
DYE_ABSORPTION_START_NM = 380.0
DYE_ABSORPTION_SPACING_NM = 40.0


def smooth_basis(num_functions: int, kind: str = "polynomial", low_nm: float = 360.0, high_nm: float = 760.0) -> np.ndarray:
    """[B, N] smooth functions of wavelength on the grid; a reflectance is sigmoid(Σ_b β_b φ_b).

    - 'polynomial': Legendre polynomials of degree 0..B-1 over [low_nm, high_nm]. With B = 3 this is
      Jakob & Hanika's (2019) sigmoid-quadratic model, which reaches every sRGB colour with smooth,
      bounded spectra; a larger B adds detail. Few functions tie every primary's response of a point
      together, so every frame teaches all of them.
    - 'gaussian': a constant and B-1 Gaussian bumps evenly spaced over the range (width = spacing).
    """
    if num_functions < 1:
        raise ValueError(f"the reflectance basis needs at least one function, got {num_functions}")
    x = np.clip((WAVELENGTHS_NM - low_nm) / (high_nm - low_nm) * 2.0 - 1.0, -1.0, 1.0)
    if kind == "polynomial":
        return np.stack([np.polynomial.legendre.Legendre.basis(b)(x) for b in range(num_functions)])
    if kind == "gaussian":
        basis = [np.ones_like(WAVELENGTHS_NM)]
        if num_functions > 1:
            centres = np.linspace(low_nm, high_nm, num_functions - 1)
            width = (high_nm - low_nm) / max(num_functions - 2, 1)
            basis += [np.exp(-0.5 * ((WAVELENGTHS_NM - c) / width) ** 2) for c in centres]
        return np.stack(basis)
    raise ValueError(f"unknown reflectance basis {kind!r}: 'polynomial' or 'gaussian'")


@dataclass(frozen=True)
class StructuredHeadOptions:
    """What shapes the structured heads, under the model config's own names (``RadianceHeadsConfig``):
    one value, built from the config by ``of`` and passed through either field to the heads, and the one
    place these options are checked (a ``FluoNeRFOptionError`` naming the command-line option)."""

    reflectance_basis_size: int = 3
    """B, smooth basis functions of the reflectance (``smooth_basis``)."""
    reflectance_basis: str = "polynomial"
    """'polynomial' or 'gaussian' (``smooth_basis``)."""
    num_dyes: int = NUM_DYES
    """J, scene-wide fluorescent dyes (0: reflectance only, the wavelength-preserving model)."""
    dye_absorption_start_nm: float = DYE_ABSORPTION_START_NM
    """The first dye's starting absorption peak; dye j starts at start + j · spacing."""
    dye_absorption_spacing_nm: float = DYE_ABSORPTION_SPACING_NM
    """The spacing of the dyes' starting absorption peaks."""
    specular_start: float = SPECULAR_START
    """The specular term at MLP output 0, as a fraction of a white reflector's response (> 0)."""
    dye_amount_start: float = DYE_AMOUNT_START
    """Each dye's amount at MLP output 0 (> 0): how strongly every point fluoresces at the start."""
    structured_residual: bool = False
    """Add the per-primary residual term."""

    @classmethod
    def of(cls, config: object) -> "StructuredHeadOptions":
        """The options of a model config that has every one of these fields."""
        return cls(**{f.name: getattr(config, f.name) for f in fields(cls)})

    def __post_init__(self) -> None:
        if self.num_dyes < 0:
            raise FluoNeRFOptionError(f"--pipeline.model.num-dyes cannot be negative (0 is the reflectance-only model), got {self.num_dyes}")
        for option in ("dye_amount_start", "specular_start"):
            if not getattr(self, option) > 0:
                raise FluoNeRFOptionError(
                    f"--pipeline.model.{option.replace('_', '-')} must be positive (softplus never reaches 0), got {getattr(self, option)}"
                )


@dataclass(frozen=True)
class PrimaryResponses:
    """What the structured head needs of the data set: the primaries' spectra and the camera.

    ``camera_light[c, k, λ] = coeff_scale_c · S_k(λ) · L_c(λ) · Δλ``, normalised so that a white
    reflector's largest response is 1 (the learned gain carries the exposure).
    """

    camera_light: np.ndarray
    """[C, 3, N]"""
    light: np.ndarray
    """[C, N] the primaries at their coefficient scale, normalised as ``camera_light``."""
    camera: np.ndarray
    """[3, N] the camera's sensitivities (largest value 1)."""
    normalisation: float = 1.0
    """What ``camera_light`` and ``light`` were divided by (a white reflector's largest response)."""

    @classmethod
    def from_spectra(cls, primary_spectra: np.ndarray, sensitivities: np.ndarray, coeff_scale: np.ndarray) -> "PrimaryResponses":
        light = np.asarray(primary_spectra, np.float64) * np.asarray(coeff_scale, np.float64)[:, None]
        sensitivities = np.asarray(sensitivities, np.float64)
        camera_light = sensitivities[None, :, :] * light[:, None, :] * WAVELENGTH_STEP_NM
        white = camera_light.sum(axis=-1).max()
        if not np.isfinite(white) or white <= 0:
            raise ValueError("the camera sees none of the primaries' light: the structured head needs primaries the camera responds to")
        return cls(camera_light / white, light / white, sensitivities, float(white))

    def for_lights(self, light_spectra: np.ndarray) -> "PrimaryResponses":
        """The same camera and normalisation with other lights [K, N] (each at its coefficient scale) as the primaries."""
        light = np.asarray(light_spectra, np.float64)
        camera_light = self.camera[None, :, :] * light[:, None, :] * WAVELENGTH_STEP_NM
        return PrimaryResponses(camera_light / self.normalisation, light / self.normalisation, self.camera, self.normalisation)


class HeadLights(NamedTuple):
    """The lights the structured heads' forward renders under (``StructuredRadianceHeads.lights_of``)."""

    camera_light: Tensor
    """[C, 3, N] camera response to each light, per wavelength (``PrimaryResponses.camera_light``)."""
    white: Tensor
    """[C, 3] a white reflector's response to each light."""
    light: Tensor
    """[C, N] the lights, normalised as ``camera_light``."""


_LIT_BY = threading.local()
"""Each thread's ``lit_by`` lights, by module: a render in one thread never sees another's."""


class StructuredRadianceHeads(nn.Module):
    """Diffuse spectral reflectance + specular + sparse fluorescence, rendered through C primaries.

    Args:
        responses: the primaries and camera (``PrimaryResponses``).
        geo_dim: width of the density's features (view-independent terms read only these).
        direction_dim: width of the direction encoding (the specular term reads it too).
        num_layers, layer_width: the MLPs' size.
        options: the reflectance basis, the dyes and where they start, the specular start and the residual (``StructuredHeadOptions``).
        implementation: nerfstudio MLP implementation.
        num_primaries: the field's C, checked against the responses' (None: not checked).
    """

    def __init__(
        self,
        responses: PrimaryResponses,
        geo_dim: int,
        direction_dim: int,
        num_layers: int = 2,
        layer_width: int = 64,
        options: StructuredHeadOptions = StructuredHeadOptions(),
        implementation: str = "torch",
        num_primaries: Optional[int] = None,
    ) -> None:
        super().__init__()
        self.num_primaries = responses.camera_light.shape[0]
        if num_primaries is not None and num_primaries != self.num_primaries:
            raise ValueError(f"responses are for {self.num_primaries} primaries, the field has {num_primaries}")
        self.options = options
        num_dyes = self.num_dyes = options.num_dyes
        # softplus(output + offset) = specular_start at output 0 (offset exactly 0 at the default ln 2)
        self.specular_offset = float(np.log(np.expm1(options.specular_start)))
        self.amount_offset = float(np.log(np.expm1(options.dye_amount_start)))  # the same for the dye amounts
        basis = torch.tensor(smooth_basis(options.reflectance_basis_size, options.reflectance_basis), dtype=torch.float32)
        self.register_buffer("basis", basis, persistent=False)  # [B, N]
        camera_light = torch.tensor(responses.camera_light, dtype=torch.float32)
        self.register_buffer("camera_light", camera_light, persistent=False)  # [C, 3, N]
        self.register_buffer("white", camera_light.sum(-1), persistent=False)  # [C, 3]
        self.register_buffer("light", torch.tensor(responses.light, dtype=torch.float32), persistent=False)  # [C, N]
        self.register_buffer("camera", torch.tensor(responses.camera, dtype=torch.float32), persistent=False)  # [3, N]
        self.responses = responses
        # 1 here; the model puts it on the data's scale at the first training step (RadianceHeadsMixin.gain_on_data_scale)
        self.log_gain = nn.Parameter(torch.zeros(3))
        outputs = options.reflectance_basis_size + num_dyes
        self.diffuse = MLP(in_dim=geo_dim, num_layers=num_layers, layer_width=layer_width, out_dim=outputs,
                           activation=nn.ReLU(), out_activation=None, implementation=implementation)
        self.specular = MLP(in_dim=geo_dim + direction_dim, num_layers=num_layers, layer_width=layer_width, out_dim=1,
                            activation=nn.ReLU(), out_activation=None, implementation=implementation)
        # each dye's recent peak fluorescence (``record_dye_peaks``); inf until training measures it: active
        self.register_buffer("dye_peak_linear", torch.full((num_dyes,), float("inf")))
        if num_dyes:
            # dyes start as broad absorbers (380-500 nm by default) emitting across the visible
            peaks_nm = [options.dye_absorption_start_nm + options.dye_absorption_spacing_nm * j for j in range(num_dyes)]
            ex = np.stack([np.exp(-0.5 * ((WAVELENGTHS_NM - peak) / 40.0) ** 2) for peak in peaks_nm])
            em = np.stack([np.exp(-0.5 * ((WAVELENGTHS_NM - (480.0 + 50.0 * j)) / 50.0) ** 2) for j in range(num_dyes)])
            self.absorption_logits = nn.Parameter(torch.tensor(np.log(np.expm1(np.maximum(ex, 1e-3))), dtype=torch.float32))
            self.emission_logits = nn.Parameter(torch.tensor(np.log(np.expm1(np.maximum(em, 1e-3))), dtype=torch.float32))
        self.residual = None
        if options.structured_residual:
            self.residual = MLP(in_dim=geo_dim + direction_dim, num_layers=num_layers, layer_width=layer_width,
                                out_dim=self.num_primaries * 3, activation=nn.ReLU(), out_activation=None, implementation=implementation)
            last = getattr(self.residual, "layers", [None])[-1]
            if isinstance(last, nn.Linear):  # start from the structured model alone
                nn.init.zeros_(last.weight)
                nn.init.zeros_(last.bias)
        self.softplus = nn.Softplus()

    def lights_of(self, responses: PrimaryResponses) -> HeadLights:
        """The tensors ``forward`` reads of lights ``responses``, on this module's device."""
        device = self.camera_light.device
        camera_light = torch.tensor(responses.camera_light, dtype=torch.float32, device=device)
        return HeadLights(camera_light, camera_light.sum(-1), torch.tensor(responses.light, dtype=torch.float32, device=device))

    def current_lights(self) -> HeadLights:
        """The lights ``forward`` uses when given none: those of the innermost ``lit_by`` of this thread, else the primaries."""
        lit = getattr(_LIT_BY, "lights", {}).get(id(self))
        return lit if lit is not None else HeadLights(self.camera_light, self.white, self.light)

    @contextlib.contextmanager
    def lit_by(self, light_spectra: np.ndarray) -> Iterator[None]:
        """Within this block, in this thread, the heads' C 'primaries' are ``light_spectra`` [C, N] (each at its
        coefficient scale): the radiance under any spectrum, from the learned reflectance, specular and dyes,
        with no fit onto the primaries. Nothing of the module changes: another thread (the viewer's render)
        meanwhile still renders the primaries."""
        if np.shape(light_spectra) != tuple(self.light.shape):
            raise ValueError(f"lit_by: {self.light.shape[0]} spectra of {self.light.shape[1]} samples expected, got {np.shape(light_spectra)}")
        lit = getattr(_LIT_BY, "lights", None)
        if lit is None:
            lit = _LIT_BY.lights = {}
        previous = lit.get(id(self))
        lit[id(self)] = self.lights_of(self.responses.for_lights(light_spectra))
        try:
            yield
        finally:
            if previous is None:
                lit.pop(id(self), None)
            else:
                lit[id(self)] = previous

    def active_dyes(self) -> Tensor:
        """[J] bool: the dyes whose fluorescence training saw reach ``ACTIVE_DYE_LINEAR`` recently."""
        return self.dye_peak_linear >= ACTIVE_DYE_LINEAR

    @torch.no_grad()
    def record_dye_peaks(self, peaks_linear: Tensor) -> None:
        """Fold one training batch's per-dye peak fluorescence [J] (linear, after the display exposure)
        into the decaying peaks that ``active_dyes`` reads."""
        held = torch.where(torch.isinf(self.dye_peak_linear), torch.zeros_like(self.dye_peak_linear), self.dye_peak_linear * DYE_PEAK_DECAY)
        self.dye_peak_linear.copy_(torch.maximum(held, peaks_linear.to(held)))

    def dye_responses(self, light: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """Each dye's absorbed light per primary [J, C] (of ``light`` [C, N], default the primaries) and its
        emission's share per camera channel [J, 3] (summing to 1: the amount carries the scale), in head
        units before the gain."""
        spectra = self.dye_spectra()
        absorbed = spectra["absorption"] @ (self.light if light is None else light).T * WAVELENGTH_STEP_NM  # [J, C]
        emitted = spectra["emission"] @ self.camera.T * WAVELENGTH_STEP_NM  # [J, 3]
        return absorbed, emitted / emitted.sum(-1, keepdim=True).clamp_min(1e-8)

    def dye_spectra(self) -> Dict[str, Tensor]:
        """The dyes' absorption and emission spectra [J, N] (non-negative), for plots."""
        if not self.num_dyes:
            return {}
        return {"absorption": self.softplus(self.absorption_logits), "emission": self.softplus(self.emission_logits)}

    def forward(self, geo_features: Tensor, encoded_directions: Tensor, lights: Optional[HeadLights] = None) -> Dict[str, Tensor]:
        """Radiance [R, S, C, 3] (and the fluorescent part, and the dye amounts) from per-sample features,
        under ``lights`` (default: ``current_lights()``, the primaries outside a ``lit_by``)."""
        lights = self.current_lights() if lights is None else lights
        shape = geo_features.shape[:-1]
        geo = geo_features.reshape(-1, geo_features.shape[-1])
        gain = torch.exp(self.log_gain)
        diffuse_out = self.diffuse(geo).float()
        reflectance = torch.sigmoid(diffuse_out[:, : self.basis.shape[0]] @ self.basis)  # [P, N] in [0, 1]
        radiance = torch.einsum("pn,ckn->pck", reflectance, lights.camera_light)
        view = torch.cat([geo, encoded_directions.reshape(len(geo), -1)], dim=-1)
        shine = self.softplus(self.specular(view).float() + self.specular_offset)
        radiance = radiance + shine[:, :, None] * lights.white[None]
        outputs: Dict[str, Tensor] = {}
        if self.residual is not None:
            residual = RESIDUAL_OUTPUT_SCALE * self.residual(view).float().view(-1, self.num_primaries, 3)
            radiance = radiance + residual
            outputs[RESIDUAL_RGB] = (residual * gain).view(*shape, self.num_primaries, 3)
        if self.num_dyes:
            amount_logits = diffuse_out[:, self.basis.shape[0] :]
            if self.amount_offset:  # not at the default: adding 0 would make the slice contiguous and move softplus' rounding
                amount_logits = amount_logits + self.amount_offset
            amounts = self.softplus(amount_logits)  # [P, J]
            active = None if self.training else self.active_dyes()  # training keeps every dye, so any can come back
            if active is not None and not bool(active.any()):  # a scene without fluorescence: no fluorescence work
                amounts = torch.zeros_like(amounts)
                fluorescent = radiance.new_zeros(radiance.shape)
            else:
                if active is not None and not bool(active.all()):
                    amounts = amounts * active.to(amounts)
                absorbed, emitted = self.dye_responses(lights.light)
                fluorescent = torch.einsum("pj,jc,jk->pck", amounts, absorbed, emitted)
                radiance = radiance + fluorescent
            outputs[FLUORESCENT_RGB] = (fluorescent * gain).view(*shape, self.num_primaries, 3)
            outputs[FLUORESCENCE_AMOUNTS] = amounts.view(*shape, self.num_dyes)
        outputs["radiance"] = (radiance * gain).view(*shape, self.num_primaries, 3)
        return outputs
