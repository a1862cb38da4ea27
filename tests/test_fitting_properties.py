"""Property-based tests of the light fit: exactness in the span, scale equivariance, ill-conditioning."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fluonerf_ns.spectra.fitting import CONSTRAINTS, LightFitConfig, LightFitWarning, fit_light, metric_root
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import display_light, named_light, single_led

#: every metric with every constraint, at the default Tikhonov weight
METRICS = [LightFitConfig(metric=m, constraint=c) for m in ("response", "spectral") for c in CONSTRAINTS]
PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
#: float64 rounding of a sum of C terms and of a backward-stable solve is a few units of 2.2e-16 per unit of
#: condition number; 1e-12 leaves a factor ~100 for C ≤ 14 terms
ROUNDING = 1e-12


def unit_coefficients(fit, target, spectra, config) -> np.ndarray:
    """â: the coefficients of the primaries scaled to unit weighted norm, for a target of unit weighted norm."""
    root = metric_root(config)
    return fit.coeffs * np.linalg.norm(root @ spectra.T, axis=0) / np.linalg.norm(root @ target)


def assert_physical(fit, spectra, config) -> None:
    """The constraint each form promises: a ≥ 0, or a composed spectrum ≥ 0 up to rounding of Σ_c a_c P_c."""
    assert np.all(np.isfinite(fit.coeffs))
    if config.constraint == "nonnegative_coefficients":
        assert np.all(fit.coeffs >= 0)
    elif config.constraint == "nonnegative_light":
        composed = fit.coeffs @ spectra
        scale = np.max(np.abs(fit.coeffs) @ np.abs(spectra))  # the size of the terms the solve and the sum round
        assert composed.min() >= -ROUNDING * max(fit.condition_number, 1.0) * scale, (composed.min(), scale)


def gaussian(peak_nm: float, width_nm: float) -> np.ndarray:
    return np.exp(-0.5 * ((WAVELENGTHS_NM - peak_nm) / width_nm) ** 2)


@st.composite
def primaries(draw, min_count=3, max_count=12):
    count = draw(st.integers(min_count, max_count))
    peaks = sorted(draw(st.lists(st.floats(340, 700), min_size=count, max_size=count, unique=True)))
    widths = draw(st.lists(st.floats(8, 80), min_size=count, max_size=count))
    return np.stack([gaussian(p, w) for p, w in zip(peaks, widths)])


@PROPERTY
@given(primaries(), st.data(), st.sampled_from(METRICS))
def test_exact_for_lights_in_the_span(spectra, data, config):
    coeffs = np.array(data.draw(st.lists(st.floats(0, 10), min_size=len(spectra), max_size=len(spectra))))
    target = coeffs @ spectra
    exact = replace(config, tikhonov=0.0)
    fit = fit_light(target, spectra, exact, warn=False)
    if np.linalg.norm(target) == 0:
        assert np.all(fit.coeffs == 0)
        return
    assert fit.spectral_residual < 1e-7
    assert fit.response_error_reflective < 1e-7 and fit.response_error_fluorescent < 1e-7
    if fit.condition_number < 1e4:  # well-posed: the coefficients themselves are recovered
        np.testing.assert_allclose(fit.coeffs, coeffs, atol=1e-6 * max(1.0, coeffs.max()))
    # with Tikhonov weight τ the exact coefficients cost τ‖â‖², so the optimum's objective is at most that
    damped = fit_light(target, spectra, config, warn=False)
    exact_unit = unit_coefficients(fit, target, spectra, exact)
    assert damped.objective <= config.tikhonov * float(exact_unit @ exact_unit) * (1 + 1e-9) + ROUNDING
    assert_physical(damped, spectra, config)


@PROPERTY
@given(
    primaries(),
    st.sampled_from(["D65", "A", "FL2", "LED-B3", "blackbody:2500", "led:405"]),
    st.floats(-6, 6),
    st.sampled_from(METRICS),
)
def test_scale_equivariant_over_twelve_orders_of_magnitude(spectra, light, log10_scale, config):
    target = named_light(light)
    scale = 10.0**log10_scale
    reference = fit_light(target, spectra, config, warn=False)
    scaled = fit_light(scale * target, spectra, config, warn=False)
    assert np.all(np.isfinite(scaled.coeffs))
    np.testing.assert_allclose(scaled.coeffs, scale * reference.coeffs, rtol=1e-9, atol=1e-12 * scale)
    assert scaled.spectral_residual == pytest.approx(reference.spectral_residual, rel=1e-9, abs=1e-12)


@PROPERTY
@given(st.floats(-8, -5), st.floats(380, 640), st.sampled_from(["D65", "A", "LED-B3"]), st.sampled_from(METRICS))
def test_stable_with_near_collinear_primaries(log10_epsilon, duplicate_peak, light, config):
    """A near-duplicate d = p (1 + ε s), |s| ≤ 1, of primary p (ε ≤ 1e-5, condition numbers 1e5..1e10).

    It adds to the span only the direction ε p s. What follows, with J the minimised objective:
    - every form: J with d ≤ J without it (a_d = 0 is feasible), up to rounding; coefficients finite;
    - non-negative coefficients: moving a_d onto p is feasible without d and changes the residual by
      a_d ε W^½(p s), so √J_without − √J_with ≤ a_d ε ‖W^½ p s‖ / ‖W^½ L‖: the fit changes by O(ε);
    - signed forms may use ε p s with coefficients ~1/ε (without Tikhonov they reach 1e9), which would
      amplify the primary images' errors as much; the Tikhonov term bounds them: τ‖â‖² ≤ J_with ≤ J_without.
    """
    p = single_led(duplicate_peak)
    wiggle = np.sin(WAVELENGTHS_NM / 17.0)
    epsilon = 10.0**log10_epsilon
    base = np.stack([single_led(peak) for peak in np.linspace(365, 660, 8)])
    spectra = np.vstack([base, p, p * (1.0 + epsilon * wiggle)])
    target = named_light(light)
    fit = fit_light(target, spectra, config, warn=False)
    without = fit_light(target, spectra[:-1], config, warn=False)
    assert fit.condition_number > 1e4
    assert_physical(fit, spectra, config)
    assert fit.objective <= without.objective + ROUNDING
    if config.tikhonov > 0:
        unit = unit_coefficients(fit, target, spectra, config)
        assert config.tikhonov * float(unit @ unit) <= without.objective + ROUNDING
    if config.constraint == "nonnegative_coefficients":
        exact = replace(config, tikhonov=0.0)
        fit, without = fit_light(target, spectra, exact, warn=False), fit_light(target, spectra[:-1], exact, warn=False)
        root = metric_root(exact)
        gain = fit.coeffs[-1] * epsilon * np.linalg.norm(root @ (p * wiggle)) / np.linalg.norm(root @ target)
        assert np.sqrt(without.objective) - np.sqrt(fit.objective) <= gain + ROUNDING


def test_condition_number_reaches_1e8_and_is_reported():
    base = np.stack([single_led(p) for p in (405, 470, 530, 600)])
    duplicate = base[1] * (1 + 1e-8 * np.cos(WAVELENGTHS_NM / 13.0))
    spectra = np.vstack([base, duplicate])
    with pytest.warns(LightFitWarning, match="nearly collinear"):
        fit = fit_light(named_light("D65"), spectra, LightFitConfig(warn_response_error=1.0))
    assert fit.condition_number > 1e8
    assert np.all(np.isfinite(fit.coeffs))


@PROPERTY
@given(primaries(), st.lists(st.floats(0, 1e6, allow_subnormal=False), min_size=49, max_size=49), st.sampled_from(METRICS))
def test_never_nan(spectra, values, config):
    fit = fit_light(np.array(values), spectra, config, warn=False)
    assert_physical(fit, spectra, config)
    assert np.isfinite(fit.spectral_residual) and np.isfinite(fit.objective)


def test_tikhonov_shrinks_coefficients_and_signed_fit_can_go_negative():
    spectra = np.stack([gaussian(p, 30) for p in (450, 550, 650)])
    target = gaussian(550, 15)  # narrower than any primary: the unconstrained optimum is signed
    free = fit_light(target, spectra, LightFitConfig(constraint="unconstrained"), warn=False)
    assert free.coeffs.min() < -0.04 and (free.coeffs @ spectra).min() < -0.2  # signed, a negative light
    assert LightFitConfig(nonnegative=False) == LightFitConfig(constraint="unconstrained")  # the old option
    assert LightFitConfig(nonnegative=True).constraint == "nonnegative_coefficients"
    physical = fit_light(target, spectra, LightFitConfig(), warn=False)  # composed spectrum kept ≥ 0
    assert_physical(physical, spectra, LightFitConfig())
    assert physical.objective <= fit_light(target, spectra, LightFitConfig(constraint="nonnegative_coefficients"), warn=False).objective + ROUNDING
    plain = fit_light(target, spectra, LightFitConfig(constraint="unconstrained", tikhonov=0.0), warn=False)
    damped = fit_light(target, spectra, LightFitConfig(constraint="unconstrained", tikhonov=1.0), warn=False)
    assert np.linalg.norm(damped.coeffs) < np.linalg.norm(plain.coeffs)


def test_signed_lights_in_the_span_are_exact():
    """A display's R, G, B are (M + Y − C)/2 and so on: the default fit finds these signed coefficients."""
    spectra = np.stack([display_light(p) for p in "CMY"])
    for light, expected in {"R": (-0.5, 0.5, 0.5), "G": (0.5, -0.5, 0.5), "B": (0.5, 0.5, -0.5)}.items():
        for metric in ("response", "spectral"):
            fit = fit_light(display_light(light), spectra, LightFitConfig(metric=metric), warn=False)
            # Tikhonov τ = 1e-10 biases a well-conditioned fit by O(τ)
            np.testing.assert_allclose(fit.coeffs, expected, atol=1e-8)
            assert fit.spectral_residual < 1e-8
        old = fit_light(display_light(light), spectra, LightFitConfig(constraint="nonnegative_coefficients"), warn=False)
        assert old.spectral_residual > 0.3  # the former default cannot make a primary colour of the screen


def test_options_are_validated():
    with pytest.raises(ValueError, match=r"LightFitConfig.constraint = 'positive': expected one of nonnegative_light"):
        LightFitConfig(constraint="positive")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"LightFitConfig.metric = 'xyz'"):
        LightFitConfig(metric="xyz")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"LightFitConfig.tikhonov = -1.0: expected a finite number >= 0"):
        LightFitConfig(tikhonov=-1.0)
    with pytest.raises(ValueError, match=r"LightFitConfig.nonnegative = 'yes'"):
        LightFitConfig(nonnegative="yes")  # type: ignore[arg-type]


def test_warns_for_a_light_outside_the_span():
    spectra = np.stack([single_led(p) for p in (450, 530, 620)])
    with pytest.warns(LightFitWarning, match=r"led:365: lies far outside the span of the primaries") as caught:
        fit = fit_light(named_light("led:365"), spectra, name="led:365")
    assert fit.response_error_fluorescent > 0.5
    # the message gives the predicted errors and the level they are judged against
    message = str(caught[0].message)
    assert f"{fit.response_error_fluorescent:.1%} fluorescent" in message and "warning level 10%" in message
    # a light the primaries represent well gets no warning: CIE A on a display's C, M, Y (7 % predicted)
    display = np.stack([display_light(p) for p in "CMY"])
    warm = fit_light(named_light("A"), display, name="A", warn=False)
    assert not warm.warnings and max(warm.response_error_reflective, warm.response_error_fluorescent) < 0.1


def test_bad_inputs_are_rejected_with_their_name():
    spectra = np.stack([single_led(p) for p in (450, 530, 620)])
    with pytest.raises(ValueError, match=r"mylight: NaN or infinite"):
        fit_light(np.full(49, np.nan), spectra, name="mylight")
    with pytest.raises(ValueError, match=r"mylight: spectra must be sampled on the 49-point grid"):
        fit_light(np.ones(10), spectra, name="mylight")
