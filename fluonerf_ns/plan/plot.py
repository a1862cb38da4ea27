"""The plan's figure: candidates and chosen primaries, each target light with its fit, predicted errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fluonerf_ns.spectra.grid import WAVELENGTHS_NM


def plot_plan(plan, path: Path) -> None:
    """Write the plan's figure (``plan``: a ``CapturePlan``) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = set(plan.chosen.subset)
    targets = plan.targets
    rows = 2 + int(np.ceil(len(targets) / 4))
    figure = plt.figure(figsize=(12, 2.9 * rows))
    grid = figure.add_gridspec(rows, 4)

    axis = figure.add_subplot(grid[0, :])
    colours = plt.cm.turbo(np.linspace(0.05, 0.95, len(plan.candidates)))
    for i, (name, spectrum) in enumerate(zip(plan.candidates.names, plan.candidates.spectra)):
        peak = spectrum.max()
        if i in chosen:
            axis.plot(WAVELENGTHS_NM, spectrum / peak, color=colours[i], linewidth=2.0, label=name)
        else:
            axis.plot(WAVELENGTHS_NM, spectrum / peak, color="0.6", linewidth=0.8, linestyle="--")
    axis.plot([], [], color="0.6", linewidth=0.8, linestyle="--", label="not chosen")
    axis.set_title(f"{len(chosen)} of {len(plan.candidates)} candidate primaries chosen (peak-normalised)")
    axis.set_xlabel("wavelength, nm")
    axis.set_ylim(0.0, 1.45)  # room for the legend above the peaks
    axis.legend(fontsize=7, ncol=min(9, len(chosen) + 1), loc="upper center")
    axis.grid(True, alpha=0.3)

    chosen_spectra = plan.chosen_spectra
    for t, (name, spectrum) in enumerate(zip(targets.names, targets.spectra)):
        axis = figure.add_subplot(grid[1 + t // 4, t % 4])
        scale = spectrum.max()
        fit = plan.chosen.coeffs[t] @ chosen_spectra
        axis.plot(WAVELENGTHS_NM, spectrum / scale, color="black", linewidth=1.5, label="target")
        axis.plot(WAVELENGTHS_NM, fit / scale, color="tab:red", linewidth=1.2, label="fit (chosen)")
        axis.set_title(f"{name}: {plan.chosen.per_target[t]:.2%} predicted error", fontsize=9)
        axis.set_xlabel("wavelength, nm", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(True, alpha=0.3)
        if t == 0:
            axis.legend(fontsize=7)

    axis = figure.add_subplot(grid[rows - 1, :])
    positions = np.arange(len(targets))
    width = 0.27
    sets = [
        (f"chosen {len(plan.chosen.subset)}", plan.chosen, "tab:red"),
        (f"all {len(plan.candidates)}", plan.all_candidates, "0.4"),
        (f"best {len(plan.best_small.subset)}", plan.best_small, "tab:blue"),
    ]
    for offset, (label, errors, colour) in zip((-width, 0.0, width), sets):
        axis.bar(positions + offset, np.maximum(errors.per_target, 1e-6) * 100, width, color=colour, label=label)
    axis.set_yscale("log")
    axis.set_xticks(positions, targets.names, fontsize=8, rotation=30 if len(targets) > 8 else 0)
    axis.set_ylabel("predicted response error, % (log)")
    axis.set_title(f"objective: {plan.config.objective} over the target lights")
    axis.legend(fontsize=8)
    axis.grid(True, axis="y", alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
