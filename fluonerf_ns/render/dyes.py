"""``fluonerf-dyes``: the fluorescent dyes a structured model learned, as a plot and a CSV.

A model with structured heads (``--pipeline.model.head-type structured``) explains fluorescence by a
few scene-wide dyes, each with an absorption and an emission spectrum, and per-point amounts. This
writes each dye's spectra (peak-normalised) and its share of the rendered fluorescence in the
held-out views::

    fluonerf-dyes --load-config outputs/…/config.yml --output-dir outputs/dyes
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch
import tyro

from fluonerf_ns.lights.names import DYE_AMOUNTS
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM


class DyePlotError(ValueError):
    """The model has no learned dyes, or the output cannot be written."""


@dataclass
class LearnedDyes:
    """Peak-normalised spectra [J, N] on ``WAVELENGTHS_NM`` and each dye's share of the fluorescence."""

    absorption: np.ndarray
    emission: np.ndarray
    share: np.ndarray
    """[J] fraction of the rendered dye amounts in the views measured (sums to 1; 0 for inactive dyes)."""
    active: np.ndarray
    """[J] bool: the dyes training found fluorescence for (``StructuredRadianceHeads.active_dyes``); the others render nothing."""

    @property
    def peaks_nm(self) -> List[tuple]:
        """(absorption peak, emission peak) of each dye, nm."""
        return [(float(WAVELENGTHS_NM[np.argmax(a)]), float(WAVELENGTHS_NM[np.argmax(e)])) for a, e in zip(self.absorption, self.emission)]


def learned_dyes(model, cameras=None) -> LearnedDyes:
    """The dyes of a FluoNeRF model with structured heads; ``cameras`` (a nerfstudio Cameras) weigh their share."""
    # the vanilla backbone has coarse and fine heads: the fine network's make the images
    modules = model.structured_heads_modules() if hasattr(model, "structured_heads_modules") else []
    heads = modules[-1] if modules else None
    if heads is None or not heads.num_dyes:
        raise DyePlotError(
            "this model learned no dyes: they exist with --pipeline.model.head-type structured and --pipeline.model.num-dyes > 0 "
            f"(the model has head_type={getattr(model.config, 'head_type', 'free')!r}, num_dyes={getattr(model.config, 'num_dyes', 0)})"
        )
    with torch.no_grad():
        spectra = {k: v.double().cpu().numpy() for k, v in heads.dye_spectra().items()}
        amounts = np.zeros(heads.num_dyes)
        for index in range(0 if cameras is None else len(cameras)):
            outputs = model.get_outputs_for_camera(cameras[index : index + 1])
            amounts += outputs[DYE_AMOUNTS].reshape(-1, heads.num_dyes).double().sum(0).cpu().numpy()
    # a dye's contribution is its amount times its absorbed and emitted light; report the amounts' share
    active = heads.active_dyes().cpu().numpy()
    share = amounts / amounts.sum() if amounts.sum() > 0 else np.zeros(heads.num_dyes)
    peak = lambda s: s / np.maximum(s.max(axis=1, keepdims=True), 1e-12)  # noqa: E731
    return LearnedDyes(peak(spectra["absorption"]), peak(spectra["emission"]), share, active)


def write_dyes(dyes: LearnedDyes, output_dir: Path) -> List[Path]:
    """dyes.csv (wavelength_nm, then absorption and emission per dye) and dyes.png; written then renamed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fluonerf_ns.spectra.lights import write_spectra_csv

    output_dir.mkdir(parents=True, exist_ok=True)
    names = [f"dye{j}_{kind}" for j in range(len(dyes.share)) for kind in ("absorption", "emission")]
    spectra = np.stack([s for pair in zip(dyes.absorption, dyes.emission) for s in pair])
    csv, png = output_dir / "dyes.csv", output_dir / "dyes.png"
    write_spectra_csv(csv.with_suffix(".csv.tmp"), names, spectra)
    figure, axes = plt.subplots(1, len(dyes.share), figsize=(3.2 * len(dyes.share), 2.6), sharey=True, squeeze=False)
    for j, axis in enumerate(axes[0]):
        axis.plot(WAVELENGTHS_NM, dyes.absorption[j], color="tab:blue", label="absorption")
        axis.plot(WAVELENGTHS_NM, dyes.emission[j], color="tab:red", label="emission")
        absorb, emit = dyes.peaks_nm[j]
        state = f"{dyes.share[j]:.0%} of amounts" if dyes.active[j] else "inactive"
        axis.set_title(f"dye {j}: {state}\npeaks {absorb:.0f} → {emit:.0f} nm", fontsize=9)
        axis.set_xlabel("wavelength (nm)")
    axes[0][0].set_ylabel("relative")
    axes[0][0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(png.with_suffix(".png.tmp"), dpi=110, format="png")
    plt.close(figure)
    csv.with_suffix(".csv.tmp").replace(csv)
    png.with_suffix(".png.tmp").replace(png)
    return [csv, png]


@dataclass
class DyesCommand:
    """Plot the fluorescent dyes a structured FluoNeRF model learned."""

    load_config: Path
    """A trained model's config.yml (ns-train writes it)."""
    output_dir: Path = Path("outputs/dyes")
    """dyes.png and dyes.csv go here."""
    views: Optional[int] = 4
    """Held-out views that weigh each dye's share (None: all of them)."""

    def main(self) -> List[Path]:
        from nerfstudio.utils.eval_utils import eval_setup

        if not self.load_config.is_file():
            raise DyePlotError(f"{self.load_config}: no such config.yml")
        _, pipeline, _, _ = eval_setup(self.load_config, test_mode="test")
        cameras = pipeline.datamanager.eval_dataset.cameras
        count = len(cameras) if self.views is None else min(self.views, len(cameras))
        dyes = learned_dyes(pipeline.model, cameras[:count])
        written = write_dyes(dyes, self.output_dir)
        print(f"{int(dyes.active.sum())} of {len(dyes.active)} dyes active")
        for j, ((absorb, emit), share) in enumerate(zip(dyes.peaks_nm, dyes.share)):
            state = f"{share:.1%} of the amounts" if dyes.active[j] else "inactive: renders nothing"
            print(f"dye {j}: absorbs at {absorb:.0f} nm, emits at {emit:.0f} nm, {state}")
        print("wrote " + ", ".join(str(p) for p in written))
        return written


def entrypoint() -> None:
    """Entry point of the ``fluonerf-dyes`` console script."""
    command = tyro.cli(DyesCommand, description=__doc__)
    try:
        command.main()
    except DyePlotError as error:
        print(f"fluonerf-dyes: error: {error}", file=sys.stderr, flush=True)
        sys.exit(2)


if __name__ == "__main__":
    entrypoint()
