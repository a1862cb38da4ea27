"""What both FluoNeRF models share: each ray's light, composed outputs, display encoding, metrics."""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterator, List, Literal, Optional, Tuple

import torch
from torch import Tensor

from nerfstudio.cameras.rays import RayBundle
from nerfstudio.utils import colormaps
from nerfstudio.utils.rich_utils import CONSOLE
from rich.markup import escape

from fluonerf_ns.spectra.srgb import linear_to_srgb
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.errors import FluoNeRFDataError, FluoNeRFOptionError
from fluonerf_ns.lights.names import COEFFS_KEY, PRIMARY_STACK, VIEWING_RGB, check_light_output_names, output_name
from fluonerf_ns.lights.compose import compose, unpack_primary_stack
from fluonerf_ns.models.host import ModelHostBase
from fluonerf_ns.models.superposition import BackgroundColor
from fluonerf_ns.spectra.display_transform import DisplayTransformConfig
from fluonerf_ns.utils import checkpoint_compat
from fluonerf_ns.viewer.panel import RelightingPanel


def lpips_weights_present() -> bool:
    """torchmetrics' LPIPS needs torchvision's AlexNet weights; we never download them."""
    return (Path(torch.hub.get_dir()) / "checkpoints" / "alexnet-owt-7be5be79.pth").is_file()


def quantise_8bit(encoded: Tensor) -> Tensor:
    return torch.round(encoded.clamp(0, 1) * 255.0) / 255.0


@dataclass
class LightingModelConfig:
    """The lighting options of every FluoNeRF model config (mixed in before nerfstudio's config)."""

    background_color: BackgroundColor = "last_sample"  # type: ignore[assignment]
    """What fills transmittance left at the far end: 'last_sample' (linear, so superposition holds) or 'black'."""
    skip_inactive_heads: bool = True
    """In training, evaluate head c only on rays whose coefficient a_c is non-zero."""
    display_exposure: float = 1.0
    """Linear gain before sRGB encoding of the displayed outputs (rgb, primary_*, rgb_*)."""
    rgb_loss_space: Literal["linear", "srgb"] = "srgb"
    """Where the training loss compares the composed prediction with the pixel: 'srgb' (after encoding, so dark pixels and dim frames, e.g. under one narrow LED, weigh as in the 8-bit metrics) or 'linear' camera values."""
    relight_lights: Tuple[str, ...] = ()
    """Named lights (e.g. D65, A, led:405, blackbody:3000) rendered as extra outputs rgb_<name>, beside the data set's relight_lights."""
    compute_lpips: bool = True
    """Compute LPIPS in evaluation when torchvision's AlexNet weights are already on disk (never downloads)."""
    display_transform: DisplayTransformConfig = field(default_factory=DisplayTransformConfig)
    """How displayed outputs (rgb, primary_*, rgb_*, the viewer, fluonerf-render) turn camera RGB into colours: white balance and camera→sRGB matrix ('srgb', default) or camera RGB as is ('camera'); metrics always use camera RGB."""


def refuse_unused_options(config, config_class, unused: Dict[str, str]) -> None:
    """Raise one clear error for an inherited option set away from its default that the model ignores."""
    defaults = {f.name: f.default for f in dataclasses.fields(config_class)}
    for name, why in unused.items():
        value = getattr(config, name)
        if value != defaults[name]:
            raise FluoNeRFOptionError(
                f"--pipeline.model.{name.replace('_', '-')} {value!r}: FluoNeRF does not use this nerfacto option ({why}); "
                f"leave it at {defaults[name]!r}"
            )


def viewer_rank() -> bool:
    """Whether this process may show the viewer: nerfstudio starts it on rank 0 only under DDP."""
    return not (torch.distributed.is_available() and torch.distributed.is_initialized()) or torch.distributed.get_rank() == 0


_PRIMARY_STACKS = threading.local()
"""Each thread's ``primary_stack()`` depth, by model."""


class LightingMixin(ModelHostBase):
    """Mixed into a nerfstudio Model (``models/host.py``: what it reads of it). Expects
    ``self.kwargs['metadata']['fluonerf']`` from the dataparser."""

    primary_names: List[str]
    relight_names: List[str]
    coeff_scale: Tensor
    """[C] buffer: per-primary scale of the data's coefficients (the heads learn radiance at O(1))."""
    viewing_coeffs: Tensor
    """[C] buffer: the viewing light."""
    relight_coeffs: Tensor
    """[L, C] buffer: the relight lights."""

    def setup_lighting(self, default_num_primaries: int = 3) -> None:
        # nerfstudio's eval_setup and trainer build the pipeline before torch.load reads a checkpoint,
        # and give no hook around that load: building a FluoNeRF model is the narrowest place.
        checkpoint_compat.install()
        info = self.kwargs.get("metadata", {}).get("fluonerf")
        if info is None:
            raise ValueError("FluoNeRF models need the fluonerf-data dataparser (no light metadata found)")
        self.primary_names = list(info["primaries"])
        num_primaries = len(self.primary_names)
        # per-primary scale of the data's coefficients: the heads learn radiance at O(1)
        self.register_buffer("coeff_scale", torch.tensor(info["coeff_scale"], dtype=torch.float32))
        self.register_buffer("viewing_coeffs", torch.tensor(info["viewing_coeffs"], dtype=torch.float32))
        self.primary_spectra = info.get("primary_spectra")
        self.light_fit_config = info.get("light_fit")
        relight = dict(info.get("relight_coeffs", {}))
        named = list(self.config.relight_lights or [])
        check_light_output_names(named, "--pipeline.model.relight-lights", taken=list(relight))
        relight.update(self.fit_named_lights(named))
        self.relight_names = list(relight)
        relight_tensor = torch.tensor([relight[n] for n in self.relight_names], dtype=torch.float32)
        self.register_buffer("relight_coeffs", relight_tensor.reshape(len(self.relight_names), num_primaries))
        from fluonerf_ns.spectra.display_transform import DisplayTransform

        self.display_transform = DisplayTransform(
            getattr(self.config, "display_transform", None),
            self.primary_spectra,
            info["viewing_coeffs"],
            self.light_context.camera,
        )
        self.lpips = None
        if self.config.compute_lpips and lpips_weights_present():
            from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

            self.lpips = LearnedPerceptualImagePatchSimilarity(normalize=True)
        if viewer_rank():  # nerfstudio's viewer finds this ViewerControl on the model (rank 0 only under DDP)
            self.relighting_panel = RelightingPanel()

    def get_extra_state(self) -> Dict[str, List[str]]:
        """Saved in checkpoints: the lights the model was trained with, compared on load."""
        return {"primary_names": list(self.primary_names), "relight_names": list(self.relight_names)}

    def set_extra_state(self, state) -> None:
        """Nothing to restore: ``load_state_dict`` compared the saved lights before any tensor was copied."""

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """Load a checkpoint trained on this data set's primaries; its display lights give way to the data set's.

        The heads are tied to the primaries, so other primaries are refused with one message. Relight
        and viewing lights are not learned: they come from the data set as it is now (a checkpoint's
        lights under new names would show the wrong light; another number of them would not load).
        """
        state = reconcile_checkpoint_lights(self, dict(state_dict))
        return super().load_state_dict(state, strict=strict, assign=assign)

    def get_outputs_for_camera(self, camera, obb_box=None) -> Dict[str, Tensor]:
        """While the viewer's relighting panel is live, it answers cameras without a light (cached, recomposed)."""
        panel = getattr(self, "relighting_panel", None)
        if panel is not None and panel.takes(camera):
            return panel.outputs_for_camera(self, camera, obb_box)
        return self.field_outputs_for_camera(camera, obb_box)

    def field_outputs_for_camera(self, camera, obb_box=None) -> Dict[str, Tensor]:
        """nerfstudio's render of one camera (a field evaluation), whatever the relighting panel does."""
        return super().get_outputs_for_camera(camera, obb_box=obb_box)

    def get_rgba_image(self, outputs: Dict[str, Tensor], output_name: str = "rgb") -> Tensor:
        """The colour and opacity nerfstudio's exporters (ns-export) read: 'rgb' is the display sRGB under
        the viewing light (as the viewer shows it), not under the training frame a ray came from; any
        other colour output as it is. Alpha is the accumulation, so rays through empty space give no point."""
        name = VIEWING_RGB if output_name == "rgb" and VIEWING_RGB in outputs else output_name
        rgb = outputs[name]
        accumulation = outputs["accumulation"].to(rgb)
        return torch.cat((rgb, accumulation.reshape(*rgb.shape[:-1], 1)), dim=-1)

    def fit_named_lights(self, names) -> Dict[str, List[float]]:
        """Coefficients of relight lights given by name (any light of ``fluonerf_ns.lights.spec``'s grammar:
        ``D65``, ``led:450``, ``blackbody:3000``, ...) fitted onto the primaries' spectra."""
        if not names:
            return {}
        if self.primary_spectra is None:
            raise ValueError(
                f"relight_lights {list(names)} need the data set's 'primary_spectra' to be fitted onto the primaries"
            )
        from fluonerf_ns.lights.spec import parse_light

        context = self.light_context
        fitted = {}
        for name in names:
            light = parse_light(name, context, where="--pipeline.model.relight-lights")
            if light.coeffs is not None:
                fitted[name] = light.coeffs.tolist()
            else:  # warns (LightFitWarning) when the primaries cannot make the light
                fitted[name] = context.fit(light.spectrum, name=name, warn=True).coeffs.tolist()
        return fitted

    @property
    def light_context(self) -> LightContext:
        """The primaries, their spectra, the fit and the viewing light (``fluonerf_ns.lights.context``)."""
        return LightContext.from_model(self)

    @property
    def num_primaries(self) -> int:
        return len(self.primary_names)

    def ray_coeffs(self, ray_bundle: RayBundle) -> Tensor:
        """Each ray's C coefficients: its camera's light, or the viewing light for cameras without one."""
        metadata = ray_bundle.metadata or {}
        if COEFFS_KEY in metadata:
            return metadata[COEFFS_KEY].reshape(-1, self.num_primaries)
        num_rays = ray_bundle.origins.reshape(-1, 3).shape[0]
        return self.viewing_coeffs.to(ray_bundle.origins).expand(num_rays, -1)

    def encode_for_display(self, linear: Tensor, coeffs: Optional[Tensor] = None) -> Tensor:
        """What a person sees: the display transform (``display_transform``, white balance and the
        camera→sRGB matrix by default) of linear camera RGB under the light ``coeffs`` ([C] or [..., C])."""
        return self.display_transform.encode(linear, coeffs, self.config.display_exposure)

    def encode_camera(self, linear: Tensor) -> Tensor:
        """Camera RGB sRGB-encoded as is: the data set's space, where the metrics are computed."""
        return linear_to_srgb(linear * self.config.display_exposure)

    def head_units_to_linear(self, primary_images: Tensor) -> Tensor:
        """Per-primary images [R, C, 3] in head units (each at its primary's coefficient scale) as linear images."""
        return primary_images / self.coeff_scale.to(primary_images)[:, None]

    def lighting_outputs(self, primary_images: Tensor, coeffs: Tensor) -> Dict[str, Tensor]:
        """Outputs from per-primary images [R, C, 3] in head units and the rays' coefficients [R, C]."""
        primary_linear = self.head_units_to_linear(primary_images)
        rgb_linear = compose(primary_linear, coeffs)
        outputs = {"rgb_linear": rgb_linear, "rgb": self.encode_for_display(rgb_linear, coeffs)}
        if not self.training:
            alone = torch.eye(self.num_primaries, dtype=coeffs.dtype, device=coeffs.device)
            for index, name in enumerate(self.primary_names):
                outputs[output_name("primary", name)] = self.encode_for_display(primary_linear[:, index], alone[index])
            for index, name in enumerate(self.relight_names):
                relit = compose(primary_linear, self.relight_coeffs[index].expand_as(coeffs))
                outputs[output_name("rgb", name)] = self.encode_for_display(relit, self.relight_coeffs[index])
            viewing = self.viewing_coeffs.to(coeffs)
            outputs[VIEWING_RGB] = self.encode_for_display(compose(primary_linear, viewing.expand_as(coeffs)), viewing)
        if self._return_primary_stack:
            outputs[PRIMARY_STACK] = primary_linear.reshape(primary_linear.shape[0], -1)
        return outputs

    @contextlib.contextmanager
    def primary_stack(self) -> Iterator[None]:
        """Within this block, this thread's outputs carry ``primary_linear``: the C linear images, [..., C*3]
        (another thread's, e.g. training beside the viewer's render, do not change)."""
        depths = _PRIMARY_STACKS.__dict__.setdefault("depths", {})
        depths[id(self)] = depths.get(id(self), 0) + 1
        try:
            yield
        finally:
            depths[id(self)] -= 1
            if not depths[id(self)]:
                del depths[id(self)]

    @property
    def _return_primary_stack(self) -> bool:
        """Whether this thread is inside ``primary_stack()``."""
        return id(self) in getattr(_PRIMARY_STACKS, "depths", {})

    @torch.no_grad()
    def render_primary_images(self, camera) -> Tensor:
        """Linear images of one camera under each primary, [C, H, W, 3] (one field evaluation)."""
        with self.primary_stack():
            outputs = self.field_outputs_for_camera(camera)
        return unpack_primary_stack(outputs[PRIMARY_STACK], self.num_primaries).permute(2, 0, 1, 3).contiguous()

    def image_metrics(self, predicted_linear: Tensor, gt_linear: Tensor) -> Dict[str, float]:
        """PSNR/SSIM on linear values and on 8-bit sRGB-encoded values (as the paper); LPIPS if available."""
        from torchmetrics.functional.image import peak_signal_noise_ratio, structural_similarity_index_measure

        def nchw(image: Tensor) -> Tensor:
            return torch.moveaxis(image, -1, 0)[None]

        metrics = {}
        gt_encoded = quantise_8bit(self.encode_camera(gt_linear))  # metrics stay in camera RGB
        pred_encoded = quantise_8bit(self.encode_camera(predicted_linear))
        metrics["psnr"] = float(peak_signal_noise_ratio(pred_encoded, gt_encoded, data_range=1.0))
        metrics["ssim"] = float(structural_similarity_index_measure(nchw(pred_encoded), nchw(gt_encoded), data_range=1.0))
        gt_clipped = gt_linear.clamp(0, 1)
        pred_clipped = predicted_linear.clamp(0, 1)
        metrics["psnr_linear"] = float(peak_signal_noise_ratio(pred_clipped, gt_clipped, data_range=1.0))
        metrics["ssim_linear"] = float(
            structural_similarity_index_measure(nchw(pred_clipped), nchw(gt_clipped), data_range=1.0)
        )
        if self.lpips is not None:
            metrics["lpips"] = float(self.lpips(nchw(pred_encoded), nchw(gt_encoded)))
        return metrics

    def get_image_metrics_and_images(
        self, outputs: Dict[str, Tensor], batch: Dict[str, Tensor]
    ) -> Tuple[Dict[str, float], Dict[str, Tensor]]:
        gt_linear = batch["image"].to(outputs["rgb_linear"].device)[..., :3]
        metrics = self.image_metrics(outputs["rgb_linear"], gt_linear)
        images = {
            "img": torch.cat([self.encode_for_display(gt_linear), self.encode_for_display(outputs["rgb_linear"])], dim=1),
            "accumulation": colormaps.apply_colormap(outputs["accumulation"]),
            "depth": colormaps.apply_depth_colormap(outputs["depth"], accumulation=outputs["accumulation"]),
        }
        return metrics, images

    def linear_psnr(self, outputs: Dict[str, Tensor], batch: Dict[str, Tensor]) -> Tensor:
        gt = batch["image"].to(outputs["rgb_linear"].device)[..., :3]
        mse = torch.mean((outputs["rgb_linear"].clamp(0, 1) - gt.clamp(0, 1)) ** 2)
        return -10.0 * torch.log10(mse.clamp_min(1e-12))

    def rgb_loss(self, outputs: Dict[str, Tensor], batch: Dict[str, Tensor], key: str = "rgb_linear") -> Tensor:
        """Squared error of the composed prediction against the pixel, in linear values or, with
        ``rgb_loss_space='srgb'``, after sRGB encoding (composition stays linear either way)."""
        gt = batch["image"].to(outputs[key].device)[..., :3]
        predicted = outputs[key]
        if getattr(self.config, "rgb_loss_space", "linear") == "srgb":
            exposure = self.config.display_exposure
            predicted, gt = linear_to_srgb(predicted * exposure, clip=False), linear_to_srgb(gt * exposure, clip=False)
        return torch.mean((predicted - gt) ** 2)


def reconcile_checkpoint_lights(model: "LightingMixin", state: Dict) -> Dict:
    """A checkpoint's state with the data set's current display lights (see ``LightingMixin.load_state_dict``)."""
    saved = state.get("_extra_state") or {}
    saved_primaries = saved.get("primary_names")
    saved_scale = state.get("coeff_scale")
    num_saved = len(saved_primaries) if saved_primaries is not None else (None if saved_scale is None else saved_scale.numel())
    if (saved_primaries is not None and list(saved_primaries) != model.primary_names) or (
        num_saved is not None and num_saved != model.num_primaries
    ):
        trained = list(saved_primaries) if saved_primaries is not None else f"{num_saved} primaries"
        raise FluoNeRFDataError(
            f"checkpoint: trained with primaries {trained}, but the data set now has {model.primary_names}: the "
            "model's heads belong to the primaries it was trained on; restore the data set's 'primaries' or train again"
        )
    current = {"relight_coeffs": model.relight_coeffs, "viewing_coeffs": model.viewing_coeffs}
    saved_names = saved.get("relight_names")
    old = state.get("relight_coeffs")
    same = (
        old is not None
        and tuple(old.shape) == tuple(current["relight_coeffs"].shape)
        and (saved_names is None or list(saved_names) == model.relight_names)
        and torch.allclose(old.float().cpu(), current["relight_coeffs"].float().cpu())
    )
    if not same and (old is not None or saved_names is not None):
        before = list(saved_names) if saved_names is not None else f"{0 if old is None else old.shape[0]} light(s)"
        CONSOLE.print(
            f"relight lights changed since training: checkpoint {escape(str(before))}, data set now "
            f"{escape(str(model.relight_names))}; using the data set's",
            soft_wrap=True,
        )
    for key, value in current.items():
        state[key] = value.detach().clone()
    state["_extra_state"] = model.get_extra_state()
    return state


def active_rays_for(coeffs: Tensor, skip: bool) -> Optional[Tensor]:
    """Bool [R, C] of the heads each ray needs (non-zero coefficient), or None to evaluate all."""
    return (coeffs != 0) if skip else None
