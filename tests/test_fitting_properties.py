"""Property-based tests of the light fit: exactness in the span, scale equivariance, ill-conditioning."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fluonerf_ns.spectra.fitting import LightFitConfig, LightFitWarning, fit_light
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import named_light, single_led

METRICS = [LightFitConfig(metric="response"), LightFitConfig(metric="spectral")]
PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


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
    fit = fit_light(target, spectra, config, warn=False)
    if np.linalg.norm(target) == 0:
        assert np.all(fit.coeffs == 0)
        return
    assert fit.spectral_residual < 1e-7
    assert fit.response_error_reflective < 1e-7 and fit.response_error_fluorescent < 1e-7
    if fit.condition_number < 1e4:  # well-posed: the coefficients themselves are recovered
        np.testing.assert_allclose(fit.coeffs, coeffs, atol=1e-6 * max(1.0, coeffs.max()))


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
@given(st.floats(-8, -3), st.floats(380, 640), st.sampled_from(["D65", "A", "LED-B3"]), st.sampled_from(METRICS))
def test_stable_with_near_collinear_primaries(log10_epsilon, duplicate_peak, light, config):
    """A near-duplicate primary (condition numbers up to ~1e8) changes neither the fit's quality nor its finiteness."""
    base = np.stack([single_led(p) for p in np.linspace(365, 660, 8)])
    duplicate = single_led(duplicate_peak) * (1.0 + 10.0**log10_epsilon * np.sin(WAVELENGTHS_NM / 17.0))
    spectra = np.vstack([base, single_led(duplicate_peak), duplicate])
    target = named_light(light)
    fit = fit_light(target, spectra, config, warn=False)
    without = fit_light(target, np.vstack([base, single_led(duplicate_peak)]), config, warn=False)
    assert fit.condition_number > 1e2
    assert np.all(np.isfinite(fit.coeffs)) and np.all(fit.coeffs >= 0)
    # the duplicate adds (almost) nothing to the span: the fit is as good as without it
    assert fit.response_error_reflective <= without.response_error_reflective + 1e-6
    assert fit.response_error_fluorescent <= without.response_error_fluorescent + 1e-6
    assert np.max(np.abs(fit.coeffs)) < 1e3 * np.max(np.abs(without.coeffs)) + 1e-9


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
    assert np.all(np.isfinite(fit.coeffs)) and np.all(fit.coeffs >= 0)
    assert np.isfinite(fit.spectral_residual)


def test_tikhonov_shrinks_coefficients_and_signed_fit_can_go_negative():
    spectra = np.stack([gaussian(p, 30) for p in (450, 550, 650)])
    target = gaussian(550, 15)  # narrower than any primary: the unconstrained optimum is signed
    free = fit_light(target, spectra, LightFitConfig(nonnegative=False), warn=False)
    assert free.coeffs.min() < 0
    plain = fit_light(target, spectra, LightFitConfig(), warn=False)
    damped = fit_light(target, spectra, LightFitConfig(tikhonov=1.0), warn=False)
    assert np.linalg.norm(damped.coeffs) < np.linalg.norm(plain.coeffs)


def test_warns_for_a_light_outside_the_span():
    spectra = np.stack([single_led(p) for p in (450, 530, 620)])
    with pytest.warns(LightFitWarning, match=r"led:365: lies far outside the span of the primaries"):
        fit = fit_light(named_light("led:365"), spectra, name="led:365")
    assert fit.response_error_fluorescent > 0.5


def test_bad_inputs_are_rejected_with_their_name():
    spectra = np.stack([single_led(p) for p in (450, 530, 620)])
    with pytest.raises(ValueError, match=r"mylight: NaN or infinite"):
        fit_light(np.full(49, np.nan), spectra, name="mylight")
    with pytest.raises(ValueError, match=r"mylight: spectra must be sampled on the 49-point grid"):
        fit_light(np.ones(10), spectra, name="mylight")
