"""The capture rigs: everything the package knows about a rig, by its name.

A rig (``display``: a colour display's C, M, Y; ``lightstage``: 12 narrow-band LEDs) is a choice of
``fluonerf-synth --rig`` and ``fluonerf-demo --rig`` (``RigName``), a subcommand of
``fluonerf-process`` (its capture's processing), and a kind of bench scene whose test lights the
findings sort into short and long wavelengths. All of these read ``RIGS``.

This module sits low (``docs/architecture.md``: it imports nothing of the package) so that synth,
scripts, process and bench can all read it; it names the higher layers' code by import path
(``"package.module:attribute"``), imported only when used (``load``).

To add a rig, add an entry to ``RIGS``:

- ``name``, ``description`` (a line), ``num_primaries`` (of its default synthetic rig);
- ``synth``: the builder of its synthetic rig, ``builder(sensitivities, **keywords) -> synth.rigs.Rig``;
  ``synth_options``: the ``SynthConfig`` fields passed to it by name; ``synth_keywords``: fixed ones;
- ``process_config`` and ``process``: the ``fluonerf-process <name>`` config class and the function
  processing it (None: no real-capture processing);
- ``short_lights`` / ``long_lights``: its test lights rich in short wavelengths and the others
  (the bench's finding 1 compares the gap under each).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Dict, Literal, Mapping, Optional, Tuple


def load(path: str) -> Any:
    """The attribute an import path ``"package.module:attribute"`` names (imported now)."""
    module, _, attribute = path.partition(":")
    return getattr(importlib.import_module(module), attribute)


@dataclass(frozen=True)
class RigEntry:
    """One entry of ``RIGS`` (the module docstring says how to add one)."""

    name: str
    description: str
    num_primaries: int
    synth: str
    """Import path of the synthetic rig's builder."""
    synth_options: Tuple[str, ...] = ()
    """``SynthConfig`` fields the builder takes, by the same name."""
    synth_keywords: Mapping[str, Any] = field(default_factory=dict)
    """Fixed keyword arguments of the builder."""
    process_config: Optional[str] = None
    """Import path of the ``fluonerf-process <name>`` config (a tyro dataclass)."""
    process: Optional[str] = None
    """Import path of the function that processes such a config."""
    short_lights: Tuple[str, ...] = ()
    """Test lights rich in short wavelengths (violet, blue, green)."""
    long_lights: Tuple[str, ...] = ()
    """The other test lights the findings compare them with."""

    def synth_arguments(self, config: Any) -> Dict[str, Any]:
        """The builder's keyword arguments for a ``SynthConfig``."""
        return {**self.synth_keywords, **{name: getattr(config, name) for name in self.synth_options}}


RIGS: Dict[str, RigEntry] = {
    "display": RigEntry(
        "display",
        "a colour display (primaries C, M, Y)",
        3,
        "fluonerf_ns.synth.rigs:display_rig",
        synth_options=("display", "filtered_lights"),
        process_config="fluonerf_ns.process.configs:DisplayConfig",
        process="fluonerf_ns.process.display_capture:process_display",
        # B and G are the display's own blue and green, tested on the scenes that list them (presets.PAINTS_EXTRA_TEST_LIGHTS)
        short_lights=("P", "PB", "BG", "GY", "B", "G"),
        long_lights=("RP", "YR", "W"),
    ),
    "lightstage": RigEntry(
        "lightstage",
        "an LED light stage (12 narrow-band LEDs)",
        12,
        "fluonerf_ns.synth.rigs:lightstage_rig",
        synth_options=("led_peaks_nm", "single_bulb"),
        process_config="fluonerf_ns.process.configs:LightStageConfig",
        process="fluonerf_ns.process.lightstage_capture:process_lightstage",
        short_lights=("blue-bulb", "green-bulb"),
        long_lights=("red-bulb", "A"),
    ),
}

DEFAULT_RIG = "display"
"""The rig of ``fluonerf-synth`` and ``fluonerf-demo`` unless told."""

RigName = Literal[tuple(RIGS)]  # type: ignore[valid-type]
"""A name in ``RIGS`` (tyro shows the choices)."""


def rig_entry(name: str) -> RigEntry:
    """The entry of ``name``; a ValueError naming the known ones for any other name."""
    if name not in RIGS:
        raise ValueError(f"unknown rig {name!r}; rigs: {', '.join(RIGS)}")
    return RIGS[name]
