"""The light families: parametric lights, written ``NAME:NUMBER[:NUMBER...]`` (``led:450:20``, ``blackbody:3000``).

A family is a name, its named parameters (with units and the range the viewer's sliders offer) and a
spectrum function (colour-science's models, ``fluonerf_ns.spectra.lights``). Everything that knows
parametric lights reads ``FAMILIES``: the grammar (``lights/spec.py``: ``led:450``, a ``Light``'s
``family`` and named ``params``), the sweeps of ``fluonerf-render`` (``led:380:700`` sweeps the first
parameter, ``render/light_keyframes.py``), the interpolation between keyframes (in the parameters,
``render/light_interpolation.py``) and the viewer (one dropdown source per family, one slider per
parameter, ``viewer/relight.py`` and ``viewer/controls.py``).

To add a family, add an entry to ``FAMILIES``:

- ``name``: what the grammar reads before the first ``:`` (the family's numbers follow, in the order of
  its parameters, separated by ``separator``; trailing parameters with a ``default`` may be left out);
- ``parameters``: ``Parameter(name, label, unit, range, default, step, start, short, hint)``; the name
  is the key in ``Light.params`` and, prefixed by the family's name, the viewer's ``LightChoice``
  field and slider (``led_peak_nm``);
- ``spectrum(**params)``: the spectrum on the grid, peak 1 (raise ``ValueError`` for values it cannot make);
- ``text(params)``: how a light of the family prints (``LED 450 nm``); ``label(params)`` the viewer's
  status line (default: ``text``);
- ``viewer``: the name of its light in the viewer's dropdown (``LED``), ``number_suffix``: characters
  the numbers may end in (``3000K``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from fluonerf_ns.spectra.lights import DEFAULT_LED_HALF_WIDTH_NM, blackbody, single_led


@dataclass(frozen=True)
class Parameter:
    """One named number of a family."""

    name: str
    """Key of ``Light.params`` (``peak_nm``)."""
    label: str
    """How messages and the viewer name it (``LED peak``)."""
    unit: str
    """``nm``, ``K``, or empty."""
    range: Tuple[float, float]
    """What the viewer's slider offers (the spectrum function refuses what it cannot make)."""
    default: Optional[float] = None
    """Its value where a light text leaves it out (None: it must be given)."""
    step: float = 1.0
    """The viewer slider's step."""
    start: float = 0.0
    """The viewer slider's first value."""
    short: str = ""
    """One word for the dropdown's source name (``peak``)."""
    hint: str = ""
    """The viewer slider's tooltip."""


Params = Mapping[str, float]


@dataclass(frozen=True)
class Family:
    """One entry of ``FAMILIES`` (the module docstring says how to add one)."""

    name: str
    parameters: Tuple[Parameter, ...]
    spectrum: Callable[..., np.ndarray]
    """``spectrum(**params)``: [N] on the grid, peak 1."""
    text: Callable[[Params], str]
    """How a light of the family prints."""
    viewer: str
    """The family's light in the viewer's dropdown (``LED``)."""
    label: Optional[Callable[[Params], str]] = None
    """The viewer's name of a light of the family (default: ``text``)."""
    separator: str = ":"
    number_suffix: str = ""
    """Characters a number may end in (``Kk``: ``blackbody:3000K``)."""

    @property
    def required(self) -> int:
        """How many numbers a light text must give."""
        return sum(parameter.default is None for parameter in self.parameters)

    def read_numbers(self, text: str) -> Tuple[float, ...]:
        """The numbers after ``NAME:`` (a ValueError if one is not a number)."""
        return tuple(float(part.rstrip(self.number_suffix) if self.number_suffix else part) for part in text.split(self.separator))

    def params(self, values: Union[Params, Sequence[float]]) -> Dict[str, float]:
        """Named parameters from numbers in the parameters' order (defaults filled in) or from a mapping."""
        if isinstance(values, Mapping):
            values = [values.get(p.name, p.default) for p in self.parameters]  # type: ignore[misc]
        values = list(values)
        if len(values) > len(self.parameters):
            raise ValueError(f"{self.name} takes at most {len(self.parameters)} numbers, got {len(values)}")
        named = {}
        for index, parameter in enumerate(self.parameters):
            value = values[index] if index < len(values) else None
            value = parameter.default if value is None else value
            if value is None:
                raise ValueError(f"{self.name} needs its {parameter.label} ({parameter.unit})")
            named[parameter.name] = float(value)
        return named

    def describe(self, params: Params) -> str:
        return (self.label or self.text)(params)

    def syntax(self, sweep: bool = False) -> str:
        """``led:<peak nm>[:<half width nm>]``; with ``sweep`` the first parameter twice (start, end)."""
        parts = []
        for index, parameter in enumerate(self.parameters):
            label = parameter.label
            if label.lower().startswith(self.viewer.lower() + " "):  # "LED half width" -> "half width"
                label = label[len(self.viewer) + 1 :]
            words = [f"{label} {parameter.unit}".strip()]
            if sweep and index == 0:
                words = [f"start {parameter.unit}".strip(), f"end {parameter.unit}".strip()]
            for word in words:
                parts.append(f"[{self.separator}<{word}>]" if parameter.default is not None else f"{self.separator}<{word}>")
        return self.name + "".join(parts).replace(self.separator, ":", 1)


def _led_text(params: Params) -> str:
    peak, width = params["peak_nm"], params["half_width_nm"]
    return f"LED {peak:.0f} nm" + ("" if width == DEFAULT_LED_HALF_WIDTH_NM else f" ±{width:.0f}")


FAMILIES: Dict[str, Family] = {
    # colour-science's single-LED model (Ohno 2005)
    "led": Family(
        "led",
        (
            Parameter("peak_nm", "LED peak", "nm", (360.0, 700.0), None, 1.0, 450.0, "peak",
                      "Peak wavelength of a narrow-band LED (selects the LED light)"),
            Parameter("half_width_nm", "LED half width", "nm", (2.0, 60.0), DEFAULT_LED_HALF_WIDTH_NM, 1.0,
                      DEFAULT_LED_HALF_WIDTH_NM, "width", "Half spectral width of the LED (selects the LED light)"),
        ),
        lambda peak_nm, half_width_nm: single_led(peak_nm, half_width_nm),
        _led_text,
        "LED",
        label=lambda p: f"LED {p['peak_nm']:.0f} nm (half width {p['half_width_nm']:.0f} nm)",
    ),
    # a Planckian radiator
    "blackbody": Family(
        "blackbody",
        (
            Parameter("temperature_K", "colour temperature", "K", (1500.0, 10000.0), None, 50.0, 6500.0, "temperature",
                      "Temperature of a blackbody radiator (selects the blackbody light)"),
        ),
        lambda temperature_K: blackbody(temperature_K),
        lambda p: f"blackbody {p['temperature_K']:.0f} K",
        "Blackbody",
        number_suffix="Kk",
    ),
}


def family(name: str) -> Family:
    """The entry of ``name``; a ValueError naming the known ones for any other name."""
    if name not in FAMILIES:
        raise ValueError(f"unknown light family {name!r}: one of {', '.join(map(repr, FAMILIES))}")
    return FAMILIES[name]
