"""What a set of primaries is worth: the predicted response error of every target light's fit.

For a subset of the candidates, each target light is fitted onto the subset's spectra with the
light fit's options (``fit_light``). The fit reports the predicted relative RMS camera-response
error for its reflective and its fluorescent reference family; with materials given, the error is
also computed exactly for them: for transfer matrices T_m (camera response = T_m @ light) and the
fit's error spectrum e, √(Σ_m ‖T_m e‖² / Σ_m ‖T_m L‖²).

A target's error is the larger of the two reference families' (or the materials' error when
materials are given); the objective aggregates the targets:

- ``worst``: the largest target error (a guarantee for every target light);
- ``mean``: the mean target error;
- ``geometric-mean``: the geometric mean, i.e. the mean of the errors in dB, which is how PSNR
  averages over lights.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Literal, Optional, Sequence, Tuple

import numpy as np

from fluonerf_ns.spectra.fitting import LightFitConfig, fit_light

ObjectiveName = Literal["worst", "mean", "geometric-mean"]
OBJECTIVES: Tuple[str, ...] = ("worst", "mean", "geometric-mean")
#: errors are floored here before a geometric mean, so an exact fit does not dominate it
ERROR_FLOOR = 1e-9


@dataclass
class SubsetErrors:
    """Predicted errors of one subset of the candidates, one value per target light."""

    subset: Tuple[int, ...]
    coeffs: np.ndarray
    """[T, K] fitted coefficients of each target on the subset's primaries."""
    reflective: np.ndarray
    """[T] predicted relative response error, reflective reference family."""
    fluorescent: np.ndarray
    """[T] predicted relative response error, fluorescent reference family."""
    materials: Optional[np.ndarray]
    """[T] relative response error over the given materials (None without materials)."""
    per_target: np.ndarray
    """[T] the error the objective aggregates."""
    score: float
    """The objective (lower is better)."""


def aggregate(errors: np.ndarray, objective: str) -> float:
    """The objective of per-target errors (see the module docstring)."""
    errors = np.asarray(errors, np.float64)
    if objective == "worst":
        return float(errors.max())
    if objective == "mean":
        return float(errors.mean())
    if objective == "geometric-mean":
        return float(np.exp(np.mean(np.log(np.maximum(errors, ERROR_FLOOR)))))
    raise ValueError(f"unknown objective {objective!r}; objectives: {', '.join(OBJECTIVES)}")


def material_error(error_spectra: np.ndarray, targets: np.ndarray, transfers: np.ndarray) -> np.ndarray:
    """[T] relative RMS response error over materials with transfer matrices ``transfers`` [M, 3, N]."""
    error_responses = np.einsum("mkn,tn->tmk", transfers, error_spectra)
    target_responses = np.einsum("mkn,tn->tmk", transfers, targets)
    denominator = np.maximum((target_responses**2).sum(axis=(1, 2)), np.finfo(float).tiny)
    return np.sqrt((error_responses**2).sum(axis=(1, 2)) / denominator)


class SubsetEvaluator:
    """Scores subsets of candidate primaries for target lights; every subset is evaluated once."""

    def __init__(
        self,
        candidates: np.ndarray,
        targets: np.ndarray,
        fit_config: LightFitConfig,
        objective: str = "worst",
        transfers: Optional[np.ndarray] = None,
    ):
        if objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {objective!r}; objectives: {', '.join(OBJECTIVES)}")
        self.candidates = np.asarray(candidates, np.float64)
        self.targets = np.asarray(targets, np.float64)
        self.fit_config = fit_config
        self.objective = objective
        self.transfers = None if transfers is None else np.asarray(transfers, np.float64)
        self._cache: Dict[Tuple[int, ...], SubsetErrors] = {}

    @property
    def num_candidates(self) -> int:
        return len(self.candidates)

    @property
    def evaluations(self) -> int:
        return len(self._cache)

    def __call__(self, subset: Sequence[int]) -> SubsetErrors:
        key = tuple(sorted(int(i) for i in subset))
        if key not in self._cache:
            self._cache[key] = self._evaluate(key)
        return self._cache[key]

    def score(self, subset: Sequence[int]) -> float:
        return self(subset).score

    def _evaluate(self, subset: Tuple[int, ...]) -> SubsetErrors:
        primaries = self.candidates[list(subset)]
        fits = [fit_light(target, primaries, self.fit_config, warn=False) for target in self.targets]
        coeffs = np.stack([fit.coeffs for fit in fits])
        reflective = np.array([fit.response_error_reflective for fit in fits])
        fluorescent = np.array([fit.response_error_fluorescent for fit in fits])
        materials = None
        per_target = np.maximum(reflective, fluorescent)
        if self.transfers is not None:
            materials = material_error(self.targets - coeffs @ primaries, self.targets, self.transfers)
            per_target = materials
        return SubsetErrors(subset, coeffs, reflective, fluorescent, materials, per_target, aggregate(per_target, self.objective))
