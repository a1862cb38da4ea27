"""Measure the planner against the oracle on a generated light stage (prints the figures).

The generator's scene is rendered once at the test views under all 16 candidate LEDs and under the
target lights (exact images, one exposure for all, as ``fluonerf-synth`` does). A subset's oracle
image of a target is then the subset's primary images composed with the target's fitted
coefficients, as ``fluonerf-oracle`` does, so every subset's measured PSNR (8-bit sRGB, averaged in
dB over the test frames) is cheap. Printed: the planner's choice of K for each objective, its
measured PSNR against the best subset found exhaustively by measurement, and Spearman's rank
correlation between the predicted objective and the measured PSNR over all subsets::

    python -m fluonerf_ns.plan.oracle_check --bispectral-dir ../shared/data/bispectral \\
        [--planner-materials ../shared/data/bispectral]
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np
import scipy.stats
import tyro

from fluonerf_ns.eval.relighting_metrics import _psnr, encode_8bit
from fluonerf_ns.plan.objective import OBJECTIVES, SubsetEvaluator, aggregate
from fluonerf_ns.plan.sources import read_materials
from fluonerf_ns.spectra.srgb import linear_to_srgb
from fluonerf_ns.spectra.fitting import LightFitConfig
from fluonerf_ns.synth.config import SynthConfig
from fluonerf_ns.synth.generate import SynthSetup
from fluonerf_ns.synth.rigs import CANDIDATE_LED_PEAKS_NM, select_led_peaks


def measured_psnrs(
    stacks, target_images, coeffs: np.ndarray, subset: Tuple[int, ...], exposure: float
) -> Tuple[float, float]:
    """Mean over test frames of the sRGB PSNR of the composed oracle image (dB): on 8-bit sRGB, as
    ``fluonerf-oracle`` measures, and on unrounded sRGB values (clipped to [0, 1]), which near 58 dB
    is not dominated by which pixels cross a rounding step. Each image is composed once for both."""
    quantised, unrounded = [], []
    for stack, targets in zip(stacks, target_images):
        primaries = stack[list(subset)]
        for t, truth in enumerate(targets):
            composed = np.einsum("c,chwk->hwk", coeffs[t], primaries)
            quantised.append(_psnr(encode_8bit(composed, exposure), encode_8bit(truth, exposure)))
            unrounded.append(_psnr(linear_to_srgb(np.asarray(composed, np.float64) * exposure), linear_to_srgb(np.asarray(truth, np.float64) * exposure)))
    return float(np.mean(quantised)), float(np.mean(unrounded))


@dataclass
class PlanOracleCheck:
    """Planner's predicted ranking of LED subsets against the oracle's measured PSNR."""

    scene: str = "pumpkin"
    """Generated scene (fluonerf-synth --scene)."""
    bispectral_dir: Optional[Path] = None
    """Folder of BFC-450 files for the scene's fluorescent materials (default: parametric dyes)."""
    resolution: int = 64
    """Image width and height of the test views."""
    num_test_views: int = 2
    """Test views rendered."""
    targets: Tuple[str, ...] = ("A", "D65", "LED-B3", "FL2")
    """Target lights (the light stage's test lights, scaled as the generator scales them)."""
    num_primaries: Tuple[int, ...] = (12, 6, 3)
    """K values to check; the first is the reference the others' loss is measured against."""
    planner_materials: Tuple[str, ...] = ()
    """Materials the planner scores on (fluonerf-plan --materials; default: the fit's reference families)."""
    planner_scene_materials: bool = False
    """The planner also scores on the scene's own materials (what a user who knows them passes to fluonerf-plan --materials, e.g. a fluonerf-synth data set)."""
    light_fit: LightFitConfig = field(default_factory=LightFitConfig)
    """The fit options of the planner and the oracle."""
    seed: int = 0
    output: Optional[Path] = None
    """Also write the figures as JSON here."""
    record: Optional[Path] = None
    """Also write the default objective's figures as a run record (the format of docs/records/) here."""

    def main(self) -> Dict:
        started, cpu_started = time.perf_counter(), time.process_time()
        config = SynthConfig(
            scene=self.scene, rig="lightstage", resolution=self.resolution, num_train_views=1,
            num_test_views=self.num_test_views, led_peaks_nm=CANDIDATE_LED_PEAKS_NM, bispectral_dir=self.bispectral_dir,
            seed=self.seed, progress=False,
        )
        setup = SynthSetup.from_config(config)
        rig = setup.rig
        candidates = rig.primary_spectra
        target_spectra = np.stack([rig.light(name).spectrum for name in self.targets])
        stacks, target_images = [], []
        for view_id in (v for v in setup.cameras if v.startswith("test_")):
            view = setup.render(view_id)
            stacks.append(view.images(candidates))
            target_images.append(view.images(target_spectra))
        exposure = config.headroom / max(float(np.max(s)) for s in stacks + target_images)
        render_s = time.perf_counter() - started
        peaks = list(CANDIDATE_LED_PEAKS_NM)
        materials = read_materials(self.planner_materials) if self.planner_materials else []
        if self.planner_scene_materials:
            materials += list(setup.scene.materials)
        transfers = np.stack([m.transfer_matrix(setup.sensitivities) for m in materials]) if materials else None
        results: Dict = {"scene": self.scene, "materials": str(self.bispectral_dir or "parametric"),
                         "planner_materials": [m.name for m in materials] or "reference families", "resolution": self.resolution,
                         "test_views": self.num_test_views, "targets": list(self.targets), "by_k": {}}
        print(f"{self.scene} light stage, {len(peaks)} candidate LEDs, {self.num_test_views} test views at {self.resolution} px, "
              f"targets {', '.join(self.targets)} (render {render_s:.1f} s); planner scores on "
              f"{', '.join(m.name for m in materials) if materials else 'the fit reference families'}")
        reference_psnr = None
        for k in self.num_primaries:
            # the fits do not depend on the objective: fit once, aggregate per objective
            evaluator = SubsetEvaluator(candidates, target_spectra, self.light_fit, transfers=transfers)
            subsets = list(itertools.combinations(range(len(peaks)), k))
            errors = [evaluator(s) for s in subsets]
            measured, unquantised = np.array([measured_psnrs(stacks, target_images, e.coeffs, s, exposure) for e, s in zip(errors, subsets)]).T
            best_measured, best_unquantised = int(np.argmax(measured)), int(np.argmax(unquantised))
            near = int(np.sum(measured >= measured[best_measured] - 0.5))
            row = {"subsets": len(subsets), "best_measured": {"leds": [peaks[i] for i in subsets[best_measured]], "psnr": float(measured[best_measured])},
                   "within_half_db_of_best": near, "median_psnr": float(np.median(measured)), "objectives": {},
                   "best_unquantised": {"leds": [peaks[i] for i in subsets[best_unquantised]], "psnr": float(unquantised[best_unquantised])}}
            print(f"\nK = {k}: {len(subsets)} subsets, median {np.median(measured):.2f} dB; best by measurement "
                  f"{row['best_measured']['leds']} nm: {measured[best_measured]:.2f} dB ({near} subsets within 0.5 dB of it); "
                  f"unquantised sRGB best {row['best_unquantised']['leds']} nm: {unquantised[best_unquantised]:.2f} dB")
            for name in OBJECTIVES:
                scores = np.array([aggregate(e.per_target, name) for e in errors])
                chosen = int(np.argmin(scores))
                rho = float(scipy.stats.spearmanr(-scores, measured).statistic)
                rank = 1 + int(np.sum(measured > measured[chosen]))
                row["objectives"][name] = {
                    "leds": [peaks[i] for i in subsets[chosen]], "predicted": float(scores[chosen]), "psnr": float(measured[chosen]),
                    "gap_db": float(measured[best_measured] - measured[chosen]), "measured_rank": rank, "spearman": rho,
                    "psnr_unquantised": float(unquantised[chosen]), "gap_db_unquantised": float(unquantised[best_unquantised] - unquantised[chosen]),
                    "rank_unquantised": 1 + int(np.sum(unquantised > unquantised[chosen])),
                    "spearman_unquantised": float(scipy.stats.spearmanr(-scores, unquantised).statistic),
                }
                print(f"  objective {name:>14}: planner picks {row['objectives'][name]['leds']} nm, predicted {scores[chosen]:.3%}, "
                      f"measured {measured[chosen]:.2f} dB (gap to best {measured[best_measured] - measured[chosen]:.2f} dB, "
                      f"measured rank {rank} of {len(subsets)}); Spearman(predicted, measured) = {rho:.3f}; unquantised "
                      f"{unquantised[chosen]:.2f} dB, gap {unquantised[best_unquantised] - unquantised[chosen]:.2f} dB, "
                      f"Spearman {row['objectives'][name]['spearman_unquantised']:.3f}")
            if k == 12:
                greedy = tuple(peaks.index(p) for p in select_led_peaks(12))
                row["generator_default"] = {"leds": [peaks[i] for i in greedy], "psnr": float(measured[subsets.index(greedy)])}
                print(f"  generator's default 12 (greedy, select_led_peaks) {row['generator_default']['leds']} nm: {row['generator_default']['psnr']:.2f} dB")
            if reference_psnr is None:
                reference_psnr = row
            else:
                for name, figures in row["objectives"].items():
                    ref = reference_psnr["objectives"][name]
                    figures["predicted_loss_vs_first"] = figures["predicted"] / max(ref["predicted"], 1e-12)
                    figures["measured_loss_db_vs_first"] = ref["psnr"] - figures["psnr"]
                    print(f"  {name:>14} vs K = {self.num_primaries[0]}: predicted error x{figures['predicted_loss_vs_first']:.2f}, "
                          f"measured {figures['measured_loss_db_vs_first']:.2f} dB lower")
            results["by_k"][str(k)] = row
        results["wall_s"], results["cpu_s"] = time.perf_counter() - started, time.process_time() - cpu_started
        print(f"\n{results['wall_s']:.0f} s wall, {results['cpu_s']:.0f} CPU s")
        if self.output is not None:
            Path(self.output).write_text(json.dumps(results, indent=2))
        if self.record is not None:
            self.write_record(results)
        return results

    def write_record(self, results: Dict) -> None:
        import sys

        from fluonerf_ns.utils.records import table_record, write_record

        scored_on = "the scene's materials" if self.planner_scene_materials else (
            ", ".join(self.planner_materials) if self.planner_materials else "the fit's reference families")
        columns = ["K", "planner scores on", "planner's choice (nm)", "measured PSNR dB", "rank", "gap to best dB",
                   "Spearman", "best subset (nm)", "best PSNR dB"]
        rows = []
        for k, row in results["by_k"].items():
            chosen = row["objectives"]["geometric-mean"]
            rows.append([int(k), scored_on, " ".join(f"{p:g}" for p in chosen["leds"]), round(chosen["psnr"], 2),
                         f"{chosen['measured_rank']} of {row['subsets']}", round(chosen["gap_db"], 2), round(chosen["spearman"], 3),
                         " ".join(f"{p:g}" for p in row["best_measured"]["leds"]), round(row["best_measured"]["psnr"], 2)])
        title = f"Planner against the measured oracle: {self.scene} light stage, 16 candidate LEDs, planner on {scored_on}"
        write_record(table_record("Planner", title, ["python", "-m", "fluonerf_ns.plan.oracle_check", *sys.argv[1:]], columns, rows,
                                  notes="Oracle PSNR on 8-bit sRGB over the test frames under A, D65, LED-B3 and FL2; "
                                        "the default objective (geometric mean of the targets' errors).", order=50), self.record)
        print(f"record: {self.record}")


if __name__ == "__main__":
    tyro.cli(PlanOracleCheck).main()
