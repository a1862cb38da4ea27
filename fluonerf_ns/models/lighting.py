"""What both FluoNeRF models share: each ray's light, composed outputs, display encoding, metrics."""

from __future__ import annotations

import contextlib
import re
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

import torch
from torch import Tensor

from nerfstudio.cameras.rays import RayBundle
from nerfstudio.utils import colormaps

from fluonerf_ns.data.image_io import linear_to_srgb
from fluonerf_ns.dataparsers.fluonerf_dataparser import COEFFS_KEY
from fluonerf_ns.models.superposition import compose

PRIMARY_STACK = "primary_linear"


def output_name(prefix: str, name: str) -> str:
    """An output name safe for files and the viewer's dropdown."""
    return f"{prefix}_{re.sub(r'[^A-Za-z0-9_.-]+', '_', name)}"


def lpips_weights_present() -> bool:
    """torchmetrics' LPIPS needs torchvision's AlexNet weights; we never download them."""
    return (Path(torch.hub.get_dir()) / "checkpoints" / "alexnet-owt-7be5be79.pth").is_file()


def quantise_8bit(encoded: Tensor) -> Tensor:
    return torch.round(encoded.clamp(0, 1) * 255.0) / 255.0


def viewer_rank() -> bool:
    """Whether this process may show the viewer: nerfstudio starts it on rank 0 only under DDP."""
    return not (torch.distributed.is_available() and torch.distributed.is_initialized()) or torch.distributed.get_rank() == 0


class LightingMixin:
    """Mixed into a nerfstudio Model. Expects ``self.kwargs['metadata']['fluonerf']`` from the dataparser."""

    primary_names: List[str]
    relight_names: List[str]

    def setup_lighting(self, default_num_primaries: int = 3) -> None:
        info = self.kwargs.get("metadata", {}).get("fluonerf")  # type: ignore[attr-defined]
        if info is None:
            raise ValueError("FluoNeRF models need the fluonerf-data dataparser (no light metadata found)")
        self.primary_names = list(info["primaries"])
        num_primaries = len(self.primary_names)
        # per-primary scale of the data's coefficients: the heads learn radiance at O(1)
        self.register_buffer("coeff_scale", torch.tensor(info["coeff_scale"], dtype=torch.float32))  # type: ignore
        self.register_buffer("viewing_coeffs", torch.tensor(info["viewing_coeffs"], dtype=torch.float32))  # type: ignore
        self.primary_spectra = info.get("primary_spectra")
        self.light_fit_config = info.get("light_fit")
        relight = dict(info.get("relight_coeffs", {}))
        relight.update(self.fit_named_lights(self.config.relight_lights))  # type: ignore[attr-defined]
        self.relight_names = list(relight)
        relight_tensor = torch.tensor([relight[n] for n in self.relight_names], dtype=torch.float32)
        self.register_buffer("relight_coeffs", relight_tensor.reshape(len(self.relight_names), num_primaries))  # type: ignore
        self._return_primary_stack = False
        self.lpips = None
        if self.config.compute_lpips and lpips_weights_present():  # type: ignore[attr-defined]
            from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

            self.lpips = LearnedPerceptualImagePatchSimilarity(normalize=True)
        if viewer_rank():
            from fluonerf_ns.viewer.panel import RelightingPanel

            # nerfstudio's viewer finds this ViewerControl on the model and sets up the relighting panel
            self.relighting_panel = RelightingPanel()

    def get_outputs_for_camera(self, camera, obb_box=None) -> Dict[str, Tensor]:
        """While the viewer's relighting panel is live, it answers cameras without a light (cached, recomposed)."""
        panel = getattr(self, "relighting_panel", None)
        if panel is not None and panel.takes(camera):
            return panel.outputs_for_camera(self, camera, obb_box)
        return self.field_outputs_for_camera(camera, obb_box)

    def field_outputs_for_camera(self, camera, obb_box=None) -> Dict[str, Tensor]:
        """nerfstudio's render of one camera (a field evaluation), whatever the relighting panel does."""
        return super().get_outputs_for_camera(camera, obb_box=obb_box)  # type: ignore[misc]

    def fit_named_lights(self, names) -> Dict[str, List[float]]:
        """Coefficients of named lights (see ``fluonerf_ns.spectra.lights``) fitted onto the primaries' spectra."""
        if not names:
            return {}
        if self.primary_spectra is None:
            raise ValueError(
                f"relight_lights {list(names)} need the data set's 'primary_spectra' to be fitted onto the primaries"
            )
        import numpy as np

        from fluonerf_ns.spectra.fitting import fit_light
        from fluonerf_ns.spectra.lights import named_light

        spectra = np.asarray(self.primary_spectra, dtype=np.float64)
        return {name: fit_light(named_light(name), spectra, self.light_fit_config, name=name).coeffs.tolist() for name in names}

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

    def encode_for_display(self, linear: Tensor) -> Tensor:
        return linear_to_srgb(linear * self.config.display_exposure)  # type: ignore[attr-defined]

    def lighting_outputs(self, primary_images: Tensor, coeffs: Tensor) -> Dict[str, Tensor]:
        """Outputs from per-primary images [R, C, 3] in head units and the rays' coefficients [R, C]."""
        primary_linear = primary_images / self.coeff_scale.to(primary_images)[:, None]
        rgb_linear = compose(primary_linear, coeffs)
        outputs = {"rgb_linear": rgb_linear, "rgb": self.encode_for_display(rgb_linear)}
        if not self.training:  # type: ignore[attr-defined]
            for index, name in enumerate(self.primary_names):
                outputs[output_name("primary", name)] = self.encode_for_display(primary_linear[:, index])
            for index, name in enumerate(self.relight_names):
                relit = compose(primary_linear, self.relight_coeffs[index].expand_as(coeffs))
                outputs[output_name("rgb", name)] = self.encode_for_display(relit)
        if self._return_primary_stack:
            outputs[PRIMARY_STACK] = primary_linear.reshape(primary_linear.shape[0], -1)
        return outputs

    @contextlib.contextmanager
    def primary_stack(self) -> Iterator[None]:
        """Within this block, outputs carry ``primary_linear``: the C linear images, [..., C*3]."""
        previous, self._return_primary_stack = self._return_primary_stack, True
        try:
            yield
        finally:
            self._return_primary_stack = previous

    @torch.no_grad()
    def render_primary_images(self, camera) -> Tensor:
        """Linear images of one camera under each primary, [C, H, W, 3] (one field evaluation)."""
        with self.primary_stack():
            outputs = self.field_outputs_for_camera(camera)
        stack = outputs[PRIMARY_STACK]
        height, width = stack.shape[:2]
        return stack.reshape(height, width, self.num_primaries, 3).permute(2, 0, 1, 3).contiguous()

    def image_metrics(self, predicted_linear: Tensor, gt_linear: Tensor) -> Dict[str, float]:
        """PSNR/SSIM on linear values and on 8-bit sRGB-encoded values (as the paper); LPIPS if available."""
        from torchmetrics.functional.image import peak_signal_noise_ratio, structural_similarity_index_measure

        def nchw(image: Tensor) -> Tensor:
            return torch.moveaxis(image, -1, 0)[None]

        metrics = {}
        gt_encoded = quantise_8bit(self.encode_for_display(gt_linear))
        pred_encoded = quantise_8bit(self.encode_for_display(predicted_linear))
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
            "img": torch.cat([self.encode_for_display(gt_linear), outputs["rgb"]], dim=1),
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
            exposure = self.config.display_exposure  # type: ignore[attr-defined]
            predicted, gt = srgb_encode_unclipped(predicted * exposure), srgb_encode_unclipped(gt * exposure)
        return torch.mean((predicted - gt) ** 2)


def srgb_encode_unclipped(linear: Tensor) -> Tensor:
    """The sRGB curve without clipping, so values above 1 (or below 0) keep a gradient."""
    knee = 0.0031308
    return torch.where(linear <= knee, 12.92 * linear, 1.055 * linear.clamp_min(knee) ** (1 / 2.4) - 0.055)


def active_rays_for(coeffs: Tensor, skip: bool) -> Optional[Tensor]:
    """Bool [R, C] of the heads each ray needs (non-zero coefficient), or None to evaluate all."""
    return (coeffs != 0) if skip else None
