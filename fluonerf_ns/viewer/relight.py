"""What the viewer's relighting panel computes, without any GUI: lights, fits and the views made from them.

The panel turns a *light choice* (the parameters of a family of ``lights/families.py``, such as an
LED's peak and width or a blackbody temperature; a preset; or hand-set weights) into the C coefficients of the primaries, and turns the C primary images of a
view into the images it shows. Changing the light never queries the field: the primary images
of the current view are kept (``viewer/cache.py``) and recomposed into lazily computed views (``viewer/views.py``), a C×3 weighted sum per pixel.

Views (outputs of the model while the panel is live):

``rgb``
    the view relit by the chosen light, Σ_c a_c I_c (display-encoded).
``fluorescence``
    |relit − WB(white)|: where the relit image departs from a von Kries white balance of the
    white-light image. ``white`` = Σ_c w_c I_c is the image under the viewing light w (what the
    viewer shows by default); the per-channel gains are g_k = (Σ_c a_c r_ck) / (Σ_c w_c r_ck),
    with r_c the camera RGB of a perfect white reflector under primary c, computed from the
    primaries' spectra and the fit's camera sensitivities. The white reflector under the new
    light is thus seen *through the fitted coefficients* a, not through the target spectrum.
    A reflective, spectrally flat surface gives zero; fluorescent surfaces (which re-emit at
    their own colour, whatever the light) light up. Strongly coloured reflective surfaces under
    narrow-band lights depart too, less: von Kries scaling is exact only for flat spectra.
    Without primary spectra, r_c is the grey-world estimate: the mean colour of primary image
    c over the view.
``white_light`` / ``white_balanced``
    the white-light image and its white balance g ⊙ white, the two terms of the difference.
``primary_<name>``
    one primary alone at coefficient 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import Tensor

from fluonerf_ns.lights.compose import compose
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.families import FAMILIES, Family, Parameter
from fluonerf_ns.lights.power import SAME_POWER, light_power, primary_powers, same_power_scale
from fluonerf_ns.lights.spec import parametric, parse_light
from fluonerf_ns.viewer.views import (
    VIEW_FLUORESCENCE,
    VIEW_RGB,
    VIEW_RGB_LINEAR,
    VIEW_WHITE,
    VIEW_WHITE_BALANCED,
    Encode,
    LazyOutputs,
    once,
)
from fluonerf_ns.spectra.camera import camera_response
from fluonerf_ns.spectra.fitting import LightFit, LightFitConfig
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import illuminant_names

SOURCE_MANUAL = "Hand-set weights"
SOURCE_WHITE = "White (viewing light)"
INTENSITY_RANGE = (0.0, 4.0)


def family_source(entry: Family) -> str:
    """The dropdown's source of a family's sliders: ``LED (peak/width sliders)``."""
    words = [parameter.short or parameter.name for parameter in entry.parameters]
    return f"{entry.viewer} ({'/'.join(words)} slider{'s' if len(words) > 1 else ''})"


def slider_key(entry: Family, parameter: Parameter) -> str:
    """The ``LightChoice`` field and the slider of one family parameter: ``led_peak_nm``."""
    return f"{entry.name}_{parameter.name}"


#: the sources of the families' sliders, and each source's family
FAMILY_SOURCES: Dict[str, Family] = {family_source(entry): entry for entry in FAMILIES.values()}
#: every family parameter's slider: its ``LightChoice`` field -> (family, parameter)
FAMILY_SLIDERS: Dict[str, Tuple[Family, Parameter]] = {
    slider_key(entry, parameter): (entry, parameter) for entry in FAMILIES.values() for parameter in entry.parameters
}
SOURCE_LED = family_source(FAMILIES["led"])
SOURCE_BLACKBODY = family_source(FAMILIES["blackbody"])
LED_PEAK_RANGE_NM = FAMILY_SLIDERS["led_peak_nm"][1].range
LED_HALF_WIDTH_RANGE_NM = FAMILY_SLIDERS["led_half_width_nm"][1].range
TEMPERATURE_RANGE_K = FAMILY_SLIDERS["blackbody_temperature_K"][1].range
#: the range of each slider-set field of ``LightChoice`` (what reaches the fit must lie inside)
CHOICE_RANGES = {
    **{key: (parameter.label, parameter.unit, parameter.range) for key, (_, parameter) in FAMILY_SLIDERS.items()},
    "intensity": ("intensity", "", INTENSITY_RANGE),
}


def out_of_range(name: str, value: float) -> Optional[str]:
    """Why ``value`` cannot be the choice's field ``name`` (outside its slider's range), or None."""
    label, unit, (low, high) = CHOICE_RANGES[name]
    if not (math.isfinite(value) and low <= value <= high):
        return f"{label} {value:g} {unit} is outside {low:g}–{high:g} {unit}".replace("  ", " ")
    return None

#: CIE / colour-science illuminants offered as presets (those colour-science ships)
PRESET_ILLUMINANTS = ("D65", "D50", "A", "FL2", "FL11", "LED-B3", "LED-B5", "LED-RGB1", "LED-V2")
#: narrow-band LEDs offered as presets (peak nm)
PRESET_LED_PEAKS_NM = (365, 405, 450, 470, 525, 590, 625)


class LightChoice:
    """What the panel's controls ask for: a source, and the value of every family slider
    (``FAMILY_SLIDERS``: ``LightChoice(source=SOURCE_LED, led_peak_nm=405)``, ``choice.led_peak_nm``)."""

    source: str
    """SOURCE_WHITE, SOURCE_MANUAL, a family's source (``FAMILY_SOURCES``) or a preset label."""
    intensity: float
    """Factor on the light (not on hand-set weights)."""
    same_power: bool
    """Scale the light so that its fit onto the primaries has the radiant power of the white light
    (``fluonerf_ns.lights.power``, the meaning ``fluonerf-render --light-normalization radiant`` shares)."""
    manual_weights: Tuple[float, ...]
    values: Dict[str, float]
    """The family sliders' values, by ``slider_key``."""

    def __init__(self, source: str = SOURCE_WHITE, intensity: float = 1.0, same_power: bool = True,
                 manual_weights: Tuple[float, ...] = (), values: Optional[Mapping[str, float]] = None, **sliders: float) -> None:
        object.__setattr__(self, "values", {key: parameter.start for key, (_, parameter) in FAMILY_SLIDERS.items()})
        self.source, self.intensity, self.same_power, self.manual_weights = source, intensity, same_power, manual_weights
        for key, value in {**(values or {}), **sliders}.items():
            if key not in FAMILY_SLIDERS:
                raise TypeError(f"LightChoice has no field {key!r}")
            self.values[key] = value

    def __getattr__(self, name: str):
        values = self.__dict__.get("values", {})
        if name in values:
            return values[name]
        raise AttributeError(f"LightChoice has no field {name!r}")

    def __setattr__(self, name: str, value) -> None:
        if name in FAMILY_SLIDERS:
            self.values[name] = value
        else:
            object.__setattr__(self, name, value)

    def copy(self) -> "LightChoice":
        return LightChoice(self.source, self.intensity, self.same_power, self.manual_weights, dict(self.values))

    def family_params(self, entry: Family) -> Dict[str, float]:
        """The named parameters of ``entry`` its sliders set."""
        return {parameter.name: float(self.values[slider_key(entry, parameter)]) for parameter in entry.parameters}

    def __eq__(self, other) -> bool:
        return isinstance(other, LightChoice) and vars(self) == vars(other)

    def __repr__(self) -> str:
        return f"LightChoice({', '.join(f'{k}={v!r}' for k, v in vars(self).items())})"


@dataclass
class ComposedLight:
    """A light turned into coefficients of the primaries."""

    coeffs: np.ndarray
    """Final coefficients [C] (power normalisation and intensity applied)."""
    label: str
    target: Optional[np.ndarray] = None
    """Target spectrum [N] at the scale of ``coeffs``, or None for a light given by coefficients."""
    fit: Optional[LightFit] = None
    notes: List[str] = field(default_factory=list)


@dataclass(frozen=True)
class Preset:
    label: str
    kind: str  # "spectrum" | "coeffs"
    spectrum: Optional[np.ndarray] = None
    coeffs: Optional[np.ndarray] = None


class Relighter:
    """Lights, fits and views of one model's primaries.

    Args:
        primary_names: the C primaries.
        primary_spectra: [C, N] spectra on the grid, or None (then only coefficient lights).
        fit_config: how spectral lights are fitted onto the primaries.
        white_coeffs: the viewing light's coefficients (the "white" light).
        relight: the data set's / model's relight lights, name -> coefficients.
        test_lights: lights of the evaluation frames, name -> coefficients (presets "Test light: …").
    """

    def __init__(
        self,
        primary_names: Sequence[str],
        primary_spectra: Optional[np.ndarray],
        fit_config: Optional[LightFitConfig],
        white_coeffs: Sequence[float],
        relight: Optional[Mapping[str, Sequence[float]]] = None,
        test_lights: Optional[Mapping[str, Sequence[float]]] = None,
    ) -> None:
        self.primary_names = list(primary_names)
        self.num_primaries = len(self.primary_names)
        self.spectra = None if primary_spectra is None else np.asarray(primary_spectra, np.float64)
        if self.spectra is not None and self.spectra.shape != (self.num_primaries, len(WAVELENGTHS_NM)):
            raise ValueError(f"primary spectra of shape {self.spectra.shape} for {self.num_primaries} primaries")
        self.fit_config = fit_config or LightFitConfig()
        self.white = np.asarray(white_coeffs, np.float64).reshape(self.num_primaries)
        self.relight = {name: np.asarray(c, np.float64).reshape(self.num_primaries) for name, c in (relight or {}).items()}
        self.test_lights = {
            name: np.asarray(c, np.float64).reshape(self.num_primaries) for name, c in (test_lights or {}).items()
        }
        # radiant power of each primary (sum over the grid); unit power without spectra
        self.primary_power = primary_powers(self.spectra, self.num_primaries)
        self.white_power = light_power(self.white, SAME_POWER, self.spectra)
        self.context = LightContext(tuple(self.primary_names), self.spectra, self.fit_config, self.white)
        # camera RGB of a white reflector under each primary, [C, 3]
        self.white_reflector = None if self.spectra is None else camera_response(self.spectra, self.context.camera_sensitivities())
        self.presets: Dict[str, Preset] = self._make_presets()

    @classmethod
    def from_context(
        cls,
        context: LightContext,
        relight: Optional[Mapping[str, Sequence[float]]] = None,
        test_lights: Optional[Mapping[str, Sequence[float]]] = None,
    ) -> "Relighter":
        """The relighter of a model's or data set's ``LightContext``."""
        return cls(context.primary_names, context.primary_spectra, context.fit_config, context.reference_coeffs, relight, test_lights)

    @property
    def spectral(self) -> bool:
        return self.spectra is not None

    # ----------------------------------------------------------------------------------------
    # light choices

    def _make_presets(self) -> Dict[str, Preset]:
        presets: Dict[str, Preset] = {}
        for index, name in enumerate(self.primary_names):
            coeffs = np.zeros(self.num_primaries)
            coeffs[index] = 1.0
            presets[f"Primary {name} alone"] = Preset(f"Primary {name} alone", "coeffs", coeffs=coeffs)
        for name, coeffs in self.relight.items():
            presets[f"Data set: {name}"] = Preset(f"Data set: {name}", "coeffs", coeffs=coeffs)
        for name, coeffs in self.test_lights.items():
            presets[f"Test light: {name}"] = Preset(f"Test light: {name}", "coeffs", coeffs=coeffs)
        if self.spectral:
            known = set(illuminant_names())
            for name in PRESET_ILLUMINANTS:
                if name in known:
                    presets[f"CIE {name}"] = Preset(f"CIE {name}", "spectrum", spectrum=parse_light(name, self.context).spectrum)
            for peak in PRESET_LED_PEAKS_NM:
                label = f"LED {peak} nm"
                presets[label] = Preset(label, "spectrum", spectrum=parametric("led", [float(peak)]).spectrum)
        return presets

    def source_options(self) -> List[str]:
        """The light dropdown's options, in order."""
        sliders = list(FAMILY_SOURCES) if self.spectral else []
        return [SOURCE_WHITE, *sliders, SOURCE_MANUAL, *self.presets]

    def target_spectrum(self, choice: LightChoice) -> Optional[np.ndarray]:
        """The spectrum a choice asks for (peak 1), or None for a light given by coefficients."""
        entry = FAMILY_SOURCES.get(choice.source)
        if entry is not None:
            return parametric(entry.name, choice.family_params(entry)).spectrum
        preset = self.presets.get(choice.source)
        if preset is not None and preset.kind == "spectrum":
            return preset.spectrum
        return None

    def light(self, choice: LightChoice) -> ComposedLight:
        """Coefficients (and the fit, for spectral lights) of a light choice."""
        if choice.source == SOURCE_MANUAL:
            weights = np.asarray(choice.manual_weights or self.white, np.float64).reshape(self.num_primaries)
            return ComposedLight(weights.copy(), "hand-set weights")  # signed, as the fit's
        if choice.source in FAMILY_SOURCES and not self.spectral:
            raise ValueError(f"{choice.source} needs primary spectra")
        for name in CHOICE_RANGES:  # never fit a light outside the controls' ranges (e.g. a 5 K blackbody)
            problem = out_of_range(name, float(choice.intensity if name == "intensity" else choice.values[name]))
            if problem:
                raise ValueError(problem)
        notes: List[str] = []
        target = self.target_spectrum(choice)
        fit = None
        if target is not None:
            fit = self.context.fit(target, name=self.label(choice))
            raw = np.asarray(fit.coeffs, np.float64)
            notes.extend(fit.warnings)
        elif choice.source == SOURCE_WHITE:
            raw = self.white.copy()
        elif choice.source in self.presets:
            raw = np.asarray(self.presets[choice.source].coeffs, np.float64)
        else:
            raise ValueError(f"unknown light source {choice.source!r}")
        scale = float(choice.intensity)
        if choice.same_power and choice.source != SOURCE_WHITE:
            scale *= same_power_scale(raw, self.white, self.spectra, SAME_POWER)
            if not np.any(raw):
                notes.append("the primaries cannot make any of this light: all coefficients are 0")
        elif target is not None and not np.any(raw):
            notes.append("the primaries cannot make any of this light: all coefficients are 0")
        coeffs = raw * scale
        return ComposedLight(coeffs, self.label(choice), None if target is None else target * scale, fit, notes)

    @staticmethod
    def label(choice: LightChoice) -> str:
        entry = FAMILY_SOURCES.get(choice.source)
        if entry is not None:
            return entry.describe(choice.family_params(entry))
        if choice.source == SOURCE_WHITE:
            return "white (viewing light)"
        return choice.source

    def fitted_spectrum(self, coeffs: np.ndarray) -> Optional[np.ndarray]:
        """Σ_c a_c P_c on the grid (the light the primaries actually make)."""
        return None if self.spectra is None else np.asarray(coeffs, np.float64) @ self.spectra

    # ----------------------------------------------------------------------------------------
    # views

    def reflector_rgb(self, stack: Tensor) -> Tensor:
        """Camera RGB of a white reflector under each primary, [C, 3] (grey world without spectra)."""
        if self.white_reflector is not None:
            return torch.as_tensor(self.white_reflector, dtype=stack.dtype, device=stack.device)
        return stack.reshape(-1, self.num_primaries, 3).mean(dim=0)

    def white_balance_gains(self, coeffs: Tensor, stack: Tensor) -> Tensor:
        """Per-channel gains g = (Σ a_c r_c) / (Σ w_c r_c) of the von Kries white balance, [3]."""
        reflector = self.reflector_rgb(stack)
        white = torch.as_tensor(self.white, dtype=stack.dtype, device=stack.device)
        under_light = coeffs.to(stack) @ reflector
        under_white = white @ reflector
        return under_light / under_white.clamp_min(1e-12)

    def views(self, stack: Tensor, coeffs: Sequence[float], encode: "Encode", fluorescent: Optional[Tensor] = None) -> "LazyOutputs":
        """The views from linear primary images [..., C, 3]; ``encode(linear, coeffs)`` is the
        display encoding of an image under the light ``coeffs``. ``fluorescent`` ([..., C, 3], from
        structured heads) makes the fluorescence view the model's physical fluorescent term under the
        light; without it the view is the heuristic |relit − WB(white)|.

        Each view is computed when first read: the viewer shows one or two outputs per frame.
        """
        coeffs_t = torch.as_tensor(np.asarray(coeffs, np.float64), dtype=stack.dtype, device=stack.device)
        white_t = torch.as_tensor(self.white, dtype=stack.dtype, device=stack.device)
        relit = once(lambda: compose(stack, coeffs_t))
        white = once(lambda: compose(stack, white_t))
        balanced = once(lambda: white() * self.white_balance_gains(coeffs_t, stack))
        views = LazyOutputs()
        views.set_lazy(VIEW_RGB, lambda: encode(relit(), coeffs_t))
        if fluorescent is not None:
            views.set_lazy(VIEW_FLUORESCENCE, lambda: encode(compose(fluorescent.to(stack), coeffs_t), coeffs_t))
        else:
            views.set_lazy(VIEW_FLUORESCENCE, lambda: encode((relit() - balanced()).abs(), coeffs_t))
        views.set_lazy(VIEW_WHITE, lambda: encode(white(), white_t))
        views.set_lazy(VIEW_WHITE_BALANCED, lambda: encode(balanced(), coeffs_t))
        views.set_lazy(VIEW_RGB_LINEAR, lambda: relit().clamp(0.0, 1.0))
        return views


def compose_views(
    relighter: Relighter,
    stack: Tensor,
    coeffs: Sequence[float],
    encode: "Encode",
    primary_keys: Sequence[str],
    relight_keys: Mapping[str, Tensor],
    fluorescent: Optional[Tensor] = None,
) -> LazyOutputs:
    """All outputs the panel recomposes, in the order the viewer lists them: the views, each
    primary alone, each relight light, ``rgb_linear`` (all computed when read); ``fluorescent``
    as in ``Relighter.views``."""
    views = relighter.views(stack, coeffs, encode, fluorescent)
    outputs = LazyOutputs()
    for key in (VIEW_RGB, VIEW_FLUORESCENCE, VIEW_WHITE, VIEW_WHITE_BALANCED):
        outputs.set_lazy(key, lambda key=key: views[key])
    alone = torch.eye(relighter.num_primaries, dtype=stack.dtype, device=stack.device)
    for index, key in enumerate(primary_keys):
        outputs.set_lazy(key, lambda index=index: encode(stack[..., index, :], alone[index]))
    for key, relight_coeffs in relight_keys.items():
        outputs.set_lazy(
            key,
            lambda c=relight_coeffs: encode(compose(stack, c), c.to(stack)),
        )
    outputs.set_lazy(VIEW_RGB_LINEAR, lambda: views[VIEW_RGB_LINEAR])
    return outputs


def slider_step(maximum: float, steps: int = 200) -> float:
    """A round step that divides [0, maximum] into about ``steps`` steps."""
    raw = maximum / steps
    magnitude = 10 ** math.floor(math.log10(raw))
    for factor in (1, 2, 5, 10):
        if raw <= factor * magnitude:
            return factor * magnitude
    return 10 * magnitude  # pragma: no cover


def weight_slider_max(relighter: Relighter, intensity_max: float = INTENSITY_RANGE[1]) -> float:
    """Range of the weight sliders: room for any single primary at full intensity and the same power."""
    if relighter.white_power > 0:
        per_primary = relighter.white_power / relighter.primary_power.clip(1e-12)
        top = float(per_primary.max()) * intensity_max
    else:
        top = 1.0
    top = max(top, float(relighter.white.max()) * intensity_max, 1e-3)
    step = slider_step(top)
    return math.ceil(top / step) * step


__all__ = ["ComposedLight", "LightChoice", "Relighter", "compose_views", "slider_step", "weight_slider_max"]
