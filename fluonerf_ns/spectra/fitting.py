"""Fit a light's spectrum onto the primaries' spectra: the coefficients a with L ≈ Σ_c a_c P_c.

Two objectives (``LightFitConfig.metric``):

``"spectral"``
    The paper's eq. 4 taken literally: minimise the point-wise spectral error ‖L − P a‖².

``"response"`` (default)
    Minimise the *expected error of camera responses* over a family of plausible materials,
    which is what relighting actually gets wrong. For an error spectrum e = L − P a:

    - a reflective material R seen by camera channel k records Σ_λ S_k(λ) R(λ) e(λ) Δλ;
    - a fluorescent material with excitation x(λi) and emission m(λo) records
      (Σ_o S_k(λo) m(λo)) · Σ_i x(λi) e(λi) Δλ.

    Taking R and x as random smooth spectra (mean plus a squared-exponential variation of
    length scale ``smoothness_nm``; excitation weighted towards the near-UV and blue, where
    fluorescence is excited), the expected squared response error is eᵀ W e with
    W = W_refl + β W_fluor + γ I, a positive definite matrix of size N×N. The fit minimises
    ‖W^½ (L − P a)‖² + τ ‖a‖² (τ the Tikhonov weight, relative to ‖W^½ P‖²). The small γ term
    keeps the spectral shape from drifting where no material of the family looks.

    Narrow-band LEDs leave gaps between their peaks; a point-wise fit sets each LED's power
    to the light's value at its peak, whereas the camera and the absorption of a material
    integrate over bands tens of nm wide. Fitting in the response metric gets the energy of
    each band right.

Three constraints (``LightFitConfig.constraint``):

``"nonnegative_light"`` (default)
    Signed coefficients, with the composed spectrum Σ_c a_c P_c(λ) ≥ 0 at every wavelength:
    the constraint that matters physically, since superposition holds for any real a_c (a
    display's red is (M + Y − C)/2 of its C, M, Y). A least-squares problem with linear
    inequality constraints (LSI), solved exactly by Lawson & Hanson's reduction to a least-distance
    problem and non-negative least squares (SciPy's NNLS): exact for lights in the span, no
    iteration tolerance.
``"nonnegative_coefficients"``
    Every a_c ≥ 0 (non-negative least squares): the light must be a mix the rig itself can show.
    It misses warm and saturated lights on display captures (A, a red screen).
``"unconstrained"``
    Plain least squares; the composed spectrum may go negative.

Every fit reports its spectral residual, the predicted relative response error for the
reflective and for the fluorescent reference family, the primaries' condition number, and
warnings when the light lies outside what the primaries can represent.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field
from typing import List, Literal, Optional, Tuple

import numpy as np
import scipy.optimize

from fluonerf_ns.spectra.camera import DEFAULT_CAMERA, camera_sensitivities
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM


METRICS = ("response", "spectral")
CONSTRAINTS = ("nonnegative_light", "nonnegative_coefficients", "unconstrained")


class LightFitWarning(UserWarning):
    """A light that the primaries represent poorly."""


@dataclass(frozen=True)
class LightFitConfig:
    """How to fit a light spectrum onto primary spectra."""

    metric: Literal["response", "spectral"] = "response"
    """'response': expected camera-response error over reference materials; 'spectral': paper eq. 4."""
    constraint: Literal["nonnegative_light", "nonnegative_coefficients", "unconstrained"] = "nonnegative_light"
    """'nonnegative_light': signed coefficients whose composed spectrum Σ a_c P_c is ≥ 0 at every wavelength;
    'nonnegative_coefficients': every a_c ≥ 0 (the former default); 'unconstrained': plain least squares."""
    nonnegative: Optional[bool] = None
    """Deprecated alias kept for old ``light_fit`` entries: True = constraint 'nonnegative_coefficients', False = 'unconstrained'."""
    tikhonov: float = 1e-10
    """Tikhonov weight τ on ‖â‖² (â: coefficients of the unit-norm weighted primaries). A coefficient amplifies its
    primary image's error, so a signed fit should use a direction only where it gains more than it amplifies;
    1e-10 is about the variance of 16-bit quantisation, (1/65535)²: near-duplicate primaries no longer get
    coefficients of 1e9, while lights in the span are fitted to a relative residual of about τ (at most √τ‖â‖)."""
    camera: str = DEFAULT_CAMERA
    """Camera (colour-science name) whose responses define the metric."""
    smoothness_nm: float = 40.0
    """Length scale over which reference reflectances and excitation spectra vary."""
    fluorescence_weight: float = 1.0
    """Weight β of fluorescent reference materials against reflective ones."""
    excitation_edge_nm: float = 520.0
    """Excitation weight falls off (Gaussian, 60 nm) above this wavelength."""
    spectral_weight: float = 1e-3
    """Weight γ of the point-wise spectral term, relative to the material terms."""
    warn_response_error: float = 0.10
    """Warn ("lies far outside the span") when the predicted relative RMS camera-response error, reflective or
    fluorescent, exceeds this. Measured on 24 ColorChecker + 6 BFC patches (tests/test_light_fit_oracle.py):
    CIE A at 7 % gives 39 dB of 8-bit sRGB PSNR, D65 on a display at 14 % gives 32 dB."""

    def __post_init__(self) -> None:
        if self.nonnegative is not None:
            if not isinstance(self.nonnegative, bool):
                raise ValueError(f"LightFitConfig.nonnegative = {self.nonnegative!r}: expected true or false")
            alias = "nonnegative_coefficients" if self.nonnegative else "unconstrained"
            object.__setattr__(self, "constraint", alias)
            object.__setattr__(self, "nonnegative", None)
        if self.metric not in METRICS:
            raise ValueError(f"LightFitConfig.metric = {self.metric!r}: expected one of {', '.join(METRICS)}")
        if self.constraint not in CONSTRAINTS:
            raise ValueError(f"LightFitConfig.constraint = {self.constraint!r}: expected one of {', '.join(CONSTRAINTS)}")
        if not (isinstance(self.tikhonov, (int, float)) and np.isfinite(self.tikhonov) and self.tikhonov >= 0):
            raise ValueError(f"LightFitConfig.tikhonov = {self.tikhonov!r}: expected a finite number >= 0")


@dataclass
class LightFit:
    """Result of fitting one light."""

    coeffs: np.ndarray
    """Coefficients a, one per primary."""
    spectral_residual: float
    """‖L − P a‖ / ‖L‖ on the wavelength grid."""
    response_error_reflective: float
    """Predicted relative RMS camera-response error for the reflective reference family."""
    response_error_fluorescent: float
    """Predicted relative RMS camera-response error for the fluorescent reference family."""
    condition_number: float
    """Condition number of the primaries' spectra (as columns)."""
    metric: str = "response"
    constraint: str = "nonnegative_light"
    objective: float = 0.0
    """The minimised value ‖W^½(L − P a)‖² / ‖W^½ L‖² + τ ‖â‖² (â: coefficients of unit-norm weighted primaries)."""
    warnings: List[str] = field(default_factory=list)

    def summary(self) -> str:
        return (
            f"spectral residual {self.spectral_residual:.3g}, response error reflective "
            f"{self.response_error_reflective:.3g} / fluorescent {self.response_error_fluorescent:.3g}, "
            f"condition {self.condition_number:.3g}"
        )


def _squared_exponential(length_nm: float) -> np.ndarray:
    delta = WAVELENGTHS_NM[:, None] - WAVELENGTHS_NM[None, :]
    return np.exp(-0.5 * (delta / length_nm) ** 2)


@functools.lru_cache(maxsize=16)
def reference_metrics(config: LightFitConfig) -> Tuple[np.ndarray, np.ndarray]:
    """The second-moment matrices (W_refl, W_fluor) of the reference families, each trace-normalised."""
    sensitivities = camera_sensitivities(config.camera)
    kernel = _squared_exponential(config.smoothness_nm)
    # reflectances: mean 0.5 plus a smooth variation of std 0.3
    reflectance_moment = 0.25 + 0.09 * kernel
    w_refl = sum(np.outer(s, s) * reflectance_moment for s in sensitivities)
    # excitation: smooth bands, weighted towards short wavelengths; every emission is seen by the
    # camera with some gain, which is a constant factor of the metric
    envelope = np.where(
        WAVELENGTHS_NM <= config.excitation_edge_nm,
        1.0,
        np.exp(-0.5 * ((WAVELENGTHS_NM - config.excitation_edge_nm) / 60.0) ** 2),
    )
    excitation_moment = (0.25 + 0.09 * kernel) * np.outer(envelope, envelope)
    return w_refl / np.trace(w_refl), excitation_moment / np.trace(excitation_moment)


@functools.lru_cache(maxsize=16)
def metric_root(config: LightFitConfig) -> np.ndarray:
    """G with GᵀG = W (symmetric square root), the weighting applied to spectra before least squares."""
    n = len(WAVELENGTHS_NM)
    if config.metric == "spectral":
        return np.eye(n)
    w_refl, w_fluor = reference_metrics(config)
    metric = w_refl + config.fluorescence_weight * w_fluor + config.spectral_weight * np.eye(n) / n
    eigenvalues, eigenvectors = np.linalg.eigh(metric)
    return (eigenvectors * np.sqrt(np.clip(eigenvalues, 0.0, None))) @ eigenvectors.T


def _relative_quadratic(error: np.ndarray, target: np.ndarray, moment: np.ndarray) -> float:
    denominator = float(target @ moment @ target)
    if denominator <= 0:
        return 0.0 if not np.any(error) else float("inf")
    return float(np.sqrt(max(float(error @ moment @ error), 0.0) / denominator))


def _nonnegative_light_lsq(design: np.ndarray, rhs: np.ndarray, spectra: np.ndarray) -> np.ndarray:
    """min_x ‖design x − rhs‖ subject to spectra x ≥ 0 (``spectra``: [N, C], one row per wavelength).

    Lawson & Hanson (Solving Least Squares Problems, ch. 23): with design = U S Vᵀ and
    z = S Vᵀ x − Uᵀ rhs the problem becomes the least-distance problem min ‖z‖ subject to
    G̃ z ≥ h̃ (G̃ = spectra V S⁻¹, h̃ = −spectra x₀, x₀ the unconstrained optimum), whose solution
    follows from one NNLS: u ≥ 0 minimising ‖[G̃ᵀ; h̃ᵀ] u − e‖, z = −r[:-1] / r[-1] with r its
    residual. When x₀ already composes a non-negative spectrum, u = 0 and x = x₀ exactly.
    Directions of singular value below float64 resolution are dropped (minimum-norm solution).
    """
    u_matrix, singular, vt = np.linalg.svd(design, full_matrices=False)
    keep = singular > singular[0] * max(design.shape) * np.finfo(np.float64).eps
    u_matrix, singular, vt = u_matrix[:, keep], singular[keep], vt[keep]
    projected = u_matrix.T @ rhs
    to_x = vt.T / singular  # x = to_x @ (z + projected)
    unconstrained = to_x @ projected
    g_tilde = spectra @ to_x  # [N, r]
    h_tilde = -(spectra @ unconstrained)
    if np.all(h_tilde <= 0):
        return unconstrained
    # a positive scale per constraint row leaves the feasible set unchanged: unit rows condition the NNLS
    rows = np.hstack([g_tilde, h_tilde[:, None]])
    row_norms = np.linalg.norm(rows, axis=1)
    rows = rows[row_norms > 0] / row_norms[row_norms > 0, None]
    target = np.zeros(rows.shape[1])
    target[-1] = 1.0
    weights, _ = scipy.optimize.nnls(rows.T, target, maxiter=50 * rows.shape[0])
    residual = rows.T @ weights - target
    # x = 0 is always feasible, so the residual's last entry is nonzero (≈ −1 at the optimum's scale)
    z = -residual[:-1] / residual[-1]
    return to_x @ (z + projected)


def fit_light(
    target: np.ndarray,
    primaries: np.ndarray,
    config: Optional[LightFitConfig] = None,
    name: str = "light",
    warn: bool = True,
) -> LightFit:
    """Fit ``target`` (spectrum on the grid, [N]) onto ``primaries`` ([C, N]).

    The problem is solved in float64 after scaling the target and each primary to unit weighted
    norm, so results are scale-equivariant and free of under/overflow for intensities far from 1.
    """
    config = config or LightFitConfig()
    target = np.asarray(target, np.float64)
    primaries = np.atleast_2d(np.asarray(primaries, np.float64))
    if target.shape != WAVELENGTHS_NM.shape or primaries.shape[1:] != WAVELENGTHS_NM.shape:
        raise ValueError(
            f"{name}: spectra must be sampled on the {len(WAVELENGTHS_NM)}-point grid, "
            f"got target {target.shape} and primaries {primaries.shape}"
        )
    if not (np.all(np.isfinite(target)) and np.all(np.isfinite(primaries))):
        raise ValueError(f"{name}: NaN or infinite value in the spectra to fit")
    num_primaries = primaries.shape[0]
    messages: List[str] = []

    root = metric_root(config)
    design = root @ primaries.T  # [N, C]
    rhs = root @ target
    column_norms = np.linalg.norm(design, axis=0)
    if np.any(column_norms == 0):
        raise ValueError(f"{name}: primary {int(np.argmin(column_norms))} has no power on the grid")
    target_norm = float(np.linalg.norm(rhs))
    coeffs = np.zeros(num_primaries)
    objective = 0.0
    if target_norm > 0:
        scaled_design = design / column_norms
        scaled_rhs = rhs / target_norm
        if config.tikhonov > 0:
            # columns have unit norm, so the relative weight is the weight itself
            scaled_design = np.vstack([scaled_design, np.sqrt(config.tikhonov) * np.eye(num_primaries)])
            scaled_rhs = np.concatenate([scaled_rhs, np.zeros(num_primaries)])
        if config.constraint == "nonnegative_coefficients":
            solution, _ = scipy.optimize.nnls(scaled_design, scaled_rhs, maxiter=50 * num_primaries)
        elif config.constraint == "nonnegative_light":
            solution = _nonnegative_light_lsq(scaled_design, scaled_rhs, primaries.T / column_norms)
        else:
            solution = np.linalg.lstsq(scaled_design, scaled_rhs, rcond=None)[0]
        objective = float(np.sum((scaled_design @ solution - scaled_rhs) ** 2))
        coeffs = solution * target_norm / column_norms

    error = target - coeffs @ primaries
    spectral_norm = float(np.linalg.norm(target))
    spectral_residual = float(np.linalg.norm(error) / spectral_norm) if spectral_norm > 0 else 0.0
    w_refl, w_fluor = reference_metrics(
        LightFitConfig(camera=config.camera, smoothness_nm=config.smoothness_nm, excitation_edge_nm=config.excitation_edge_nm)
    )
    error_refl = _relative_quadratic(error, target, w_refl)
    error_fluor = _relative_quadratic(error, target, w_fluor)
    singular_values = np.linalg.svd(primaries.T, compute_uv=False)
    condition = float(singular_values[0] / singular_values[-1]) if singular_values[-1] > 0 else float("inf")

    worst = max(error_refl, error_fluor)
    if worst > config.warn_response_error:
        messages.append(
            f"{name}: lies far outside the span of the primaries: predicted camera-response error "
            f"{error_refl:.1%} reflective, {error_fluor:.1%} fluorescent (relative RMS over smooth reference "
            f"materials; warning level {config.warn_response_error:.0%})"
        )
    if condition > 1e6:
        messages.append(f"{name}: primaries are nearly collinear (condition number {condition:.3g})")
    if warn:
        for message in messages:
            warnings.warn(message, LightFitWarning, stacklevel=2)
    return LightFit(
        coeffs=coeffs,
        spectral_residual=spectral_residual,
        response_error_reflective=error_refl,
        response_error_fluorescent=error_fluor,
        condition_number=condition,
        metric=config.metric,
        constraint=config.constraint,
        objective=objective,
        warnings=messages,
    )
