"""A nerfstudio InputDataset that serves linear images and masks clipped pixels."""

from __future__ import annotations

from typing import Dict, Literal

import numpy as np
import torch

from nerfstudio.data.datasets.base_dataset import InputDataset
from nerfstudio.data.utils.data_utils import get_image_mask_tensor_from_path

from fluonerf_ns.data.image_io import cv2  # image_io enables OpenEXR before cv2's first import
from fluonerf_ns.data.image_io import read_linear_image
from fluonerf_ns.spectra.srgb import linear_to_srgb
from fluonerf_ns.lights.errors import FluoNeRFDataError


class FluoNeRFDataset(InputDataset):
    """Images as linear float32 values (decoded from sRGB when the data set says so).

    Every item carries a ``mask`` that excludes clipped pixels (any channel at the saturation
    level), combined with the data set's own masks, so that the loss only sees pixels for which
    superposition holds.
    """

    def __init__(self, dataparser_outputs, scale_factor: float = 1.0):
        super().__init__(dataparser_outputs, scale_factor)
        info = self.metadata.get("fluonerf", {})
        self.image_encoding = info.get("image_encoding", "linear")
        self.saturation_level = float(info.get("saturation_level", 0.999))

    def _read(self, image_idx: int):
        path = self._dataparser_outputs.image_filenames[image_idx]
        try:
            return read_linear_image(path, self.image_encoding, self.saturation_level, self.scale_factor)
        except (ValueError, OSError, cv2.error) as error:  # the dataparser checked headers; decoding can still fail
            raise FluoNeRFDataError.at(path, f"image {image_idx} of this split could not be decoded: {error}") from None

    def get_numpy_image(self, image_idx: int) -> np.ndarray:
        """sRGB-encoded uint8 image, for nerfstudio code that wants 8-bit pictures."""
        linear, _ = self._read(image_idx)
        return np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8)

    def get_image_float32(self, image_idx: int) -> torch.Tensor:
        return torch.from_numpy(self._read(image_idx)[0])

    def get_data(self, image_idx: int, image_type: Literal["uint8", "float32"] = "float32") -> Dict:
        linear, valid = self._read(image_idx)
        if image_type == "uint8":
            image = torch.from_numpy(np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8))
        else:
            image = torch.from_numpy(linear)
        mask = torch.from_numpy(valid)[..., None]
        if self._dataparser_outputs.mask_filenames is not None:
            user_mask = get_image_mask_tensor_from_path(
                filepath=self._dataparser_outputs.mask_filenames[image_idx], scale_factor=self.scale_factor
            )
            if user_mask.shape[:2] != mask.shape[:2]:
                raise FluoNeRFDataError(
                    f"{self._dataparser_outputs.mask_filenames[image_idx]}: mask is {tuple(user_mask.shape[:2])}, "
                    f"image is {tuple(mask.shape[:2])}"
                )
            mask = mask & user_mask.bool()
        data = {"image_idx": image_idx, "image": image, "mask": mask}
        data.update(self.get_metadata(data))
        return data
