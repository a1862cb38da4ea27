"""``plan_capture``: the whole plan from a ``PlanConfig`` (the CLI's dataclass; also the function API)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np

from fluonerf_ns.plan.frames import FramePlan, split_frames
from fluonerf_ns.plan.objective import ObjectiveName, SubsetErrors, SubsetEvaluator
from fluonerf_ns.plan.search import SearchResult, choose_subset
from fluonerf_ns.plan.sources import (
    Camera,
    NamedSpectra,
    PlanInputError,
    primary_label,
    read_camera,
    read_materials,
    read_spectra,
)
from fluonerf_ns.spectra.camera import DEFAULT_CAMERA
from fluonerf_ns.spectra.fitting import LightFitConfig
from fluonerf_ns.synth.rigs import CANDIDATE_LED_PEAKS_NM

#: the synthetic light stage's 16 candidate LEDs (365-660 nm, 12 nm half width)
DEFAULT_CANDIDATES: Tuple[str, ...] = tuple(f"led:{p:g}" for p in CANDIDATE_LED_PEAKS_NM)
#: frames per primary when no image budget is given (the paper's Table 4: 12 per LED)
DEFAULT_FRAMES_PER_PRIMARY = 12
#: the size of the small comparison set the report shows
SMALL_SET = 3


@dataclass
class PlanConfig:
    """Choose the primaries to capture under and how many frames each, for the lights to relight to."""

    candidates: Tuple[str, ...] = DEFAULT_CANDIDATES
    """Candidate primaries: named lights ('led:450', 'led:450:20', 'display:<display>' for its R, G, B), families
    ('led:380-700@20') or spectrum CSVs (wavelength_nm + one column per primary, 'file.csv:column' for one)."""
    targets: Tuple[str, ...] = ("A", "D65", "LED-B3", "FL2")
    """Lights to relight to: named lights, families ('blackbody:2000-9000', 'led:380-700') or spectrum CSVs."""
    num_primaries: Optional[int] = None
    """K, the primaries to choose (default: from --num-images at 12 frames each, else min(12, candidates))."""
    num_images: Optional[int] = None
    """N, the frames to capture (default: 12 per chosen primary, the paper's ratio)."""
    camera: str = DEFAULT_CAMERA
    """colour-science camera name, or a sensitivity CSV (wavelength_nm,R,G,B)."""
    materials: Tuple[str, ...] = ()
    """The materials to care about: BFC-450 files, fluorophore or reflectance CSVs, folders of them, reflectance specs (munsell:<notation>, checker:<patch>, grey:<value>, or checker for all 24 patches) or a fluonerf-synth data set (its scene's materials). The fits are then scored on these materials' exact responses instead of the fit's reference families (which the report still shows)."""
    dye_quantum_yield: float = 0.5
    """Quantum yield given to dyes read from fluorophore CSVs (the files carry none)."""
    objective: ObjectiveName = "geometric-mean"
    """What is minimised over the target lights: the geometric mean (= mean in dB, as PSNR averages over lights), the worst or the mean of their predicted errors."""
    light_fit: LightFitConfig = field(default_factory=LightFitConfig)
    """How each target is fitted onto the primaries (the data set's light_fit options); its camera is replaced by --camera when that is a colour-science name."""
    max_exhaustive: int = 20000
    """Search every subset when there are at most this many, else greedy selection + swap local search."""
    max_relative_exposure: float = 8.0
    """Longest suggested exposure relative to the brightest primary's."""
    max_frame_ratio: float = 3.0
    """A dim primary gets at most this many times an even share of the frames."""
    min_frames: int = 1
    """Frames every chosen primary gets at least."""
    output_dir: Path = Path("outputs/plan")
    """Where primary_spectra.csv, capture_sheet.csv, sync_template.csv, plan.md, plan.json and plan.png go."""
    overwrite: bool = False
    """Replace the output folder's plan files."""
    progress: bool = True
    """Show a progress bar while scoring subsets."""


@dataclass
class CapturePlan:
    """Everything the planner decided, with the figures behind it."""

    config: PlanConfig
    camera: Camera
    fit_config: LightFitConfig
    candidates: NamedSpectra
    targets: NamedSpectra
    material_names: List[str]
    search: SearchResult
    chosen: SubsetErrors
    all_candidates: SubsetErrors
    best_small: SubsetErrors
    """The best SMALL_SET primaries (exhaustive where affordable)."""
    best_small_method: str
    frames: List[FramePlan]
    notes: List[str] = field(default_factory=list)

    @property
    def chosen_names(self) -> List[str]:
        return [self.candidates.names[i] for i in self.chosen.subset]

    @property
    def chosen_labels(self) -> List[str]:
        """Names of the chosen primaries in the CSVs and the sync file."""
        return [plan.name for plan in self.frames]

    @property
    def chosen_spectra(self) -> np.ndarray:
        return self.candidates.spectra[list(self.chosen.subset)]


def _budget(config: PlanConfig, num_candidates: int) -> Tuple[int, int]:
    k = config.num_primaries
    if k is None:
        k = min(num_candidates, max(3, config.num_images // DEFAULT_FRAMES_PER_PRIMARY) if config.num_images else 12)
    if k < 1:
        raise PlanInputError(f"--num-primaries must be at least 1, got {k}")
    if k > num_candidates:
        raise PlanInputError(f"--num-primaries {k} is more than the {num_candidates} candidate primaries")
    n = config.num_images if config.num_images is not None else DEFAULT_FRAMES_PER_PRIMARY * k
    if n < config.min_frames * k:
        raise PlanInputError(f"--num-images {n} cannot give each of {k} primaries --min-frames {config.min_frames}")
    return k, n


def plan_capture(config: PlanConfig) -> CapturePlan:
    """Read the inputs, choose the primaries, split the frames (raises ``PlanInputError`` on bad input)."""
    camera = read_camera(config.camera)
    needed = camera.sensitive_range_nm()
    candidates = read_spectra(config.candidates, "candidates", needed)
    targets = read_spectra(config.targets, "targets", needed)
    labels = [primary_label(n) for n in candidates.names]
    if len(set(labels)) != len(labels):
        raise PlanInputError(f"candidates: names {candidates.names} give repeated primary labels {labels}")
    k, n = _budget(config, len(candidates))
    materials = read_materials(config.materials, config.dye_quantum_yield, needed) if config.materials else []
    transfers = np.stack([m.transfer_matrix(camera.sensitivities) for m in materials]) if materials else None
    notes = []
    fit_config = config.light_fit
    if camera.fit_name is not None:
        fit_config = replace(fit_config, camera=camera.fit_name)
    else:
        notes.append(
            f"camera {camera.label} is a sensitivity CSV: the fit's reference-family metric uses "
            f"{fit_config.camera} (fit_light takes a colour-science name); materials and frame signals use the CSV"
        )
    evaluator = SubsetEvaluator(candidates.spectra, targets.spectra, fit_config, config.objective, transfers)
    search = choose_subset(evaluator, k, config.max_exhaustive, config.progress)
    small_k = min(SMALL_SET, len(candidates))
    small = choose_subset(evaluator, small_k, config.max_exhaustive) if small_k != k else search
    chosen = evaluator(search.subset)
    if search.method != "exhaustive":
        notes.append(
            f"{math.comb(len(candidates), k)} subsets exceed --max-exhaustive {config.max_exhaustive}: "
            "greedy selection + swap local search (a local optimum for single swaps)"
        )
    names = [labels[i] for i in chosen.subset]
    try:
        frames = split_frames(
            names, candidates.spectra[list(chosen.subset)], camera.sensitivities, n, transfers,
            config.max_relative_exposure, config.max_frame_ratio, config.min_frames,
        )
    except ValueError as error:
        raise PlanInputError(str(error)) from None
    return CapturePlan(
        config=config,
        camera=camera,
        fit_config=fit_config,
        candidates=candidates,
        targets=targets,
        material_names=[m.name for m in materials],
        search=search,
        chosen=chosen,
        all_candidates=evaluator(range(len(candidates))),
        best_small=evaluator(small.subset),
        best_small_method=small.method,
        frames=frames,
        notes=notes,
    )


def plan_main(config: PlanConfig) -> Path:
    """Plan and write the output folder; returns it."""
    from fluonerf_ns.plan.outputs import write_plan

    plan = plan_capture(config)
    return write_plan(plan, Path(config.output_dir), overwrite=config.overwrite)
