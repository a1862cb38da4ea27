"""``fluonerf-process``: from photographs to a fluonerf data set.

Subcommands::

    fluonerf-process display    --images CAPTURE/images --references ref_C.png ref_M.png ref_Y.png \\
                                --patch-box 100 180 132 212 --output-dir data/scene
    fluonerf-process lightstage --images CAPTURE/images --sync sync.csv --primary-spectra leds.csv \\
                                --target-spectra bulbs.csv --output-dir data/scene
    fluonerf-process downscale  --data data/scene --factor 4 [--output-dir data/scene-small]
    fluonerf-process compare    --data data/scene --truth TRUTH   (synthetic captures: pose/light errors)

See docs/real_captures.md.
"""

from __future__ import annotations

import sys
from typing import Any, Callable, Dict

import numpy  # noqa: F401  (numpy and Pillow before pycolmap, see fluonerf_ns/process/sfm.py)
import PIL.Image  # noqa: F401
import tyro

from fluonerf_ns.process.errors import ProcessError
from fluonerf_ns.process.tools import CompareConfig, DownscaleConfig, compare_main, downscale_dataset
from fluonerf_ns.rigs import RIGS
from fluonerf_ns.rigs.registry import load


def _downscale(config: DownscaleConfig) -> None:
    print(f"wrote {downscale_dataset(config)}")


#: each subcommand's config and what runs it: one per rig that has a processing (``fluonerf_ns.rigs``), and the tools
COMMANDS: Dict[str, tuple] = {
    **{name: (load(entry.process_config), load(entry.process)) for name, entry in RIGS.items() if entry.process_config and entry.process},
    "downscale": (DownscaleConfig, _downscale),
    "compare": (CompareConfig, compare_main),
}
SUBCOMMANDS = {name: config for name, (config, _) in COMMANDS.items()}
"""fluonerf-process's subcommands and their configs."""


def run(config: Any) -> None:
    """Run the subcommand whose config ``config`` is."""
    process: Callable[[Any], None] = next(p for c, p in COMMANDS.values() if type(config) is c)
    process(config)


def entrypoint() -> None:
    """Entry point of the ``fluonerf-process`` console script."""
    tyro.extras.set_accent_color("bright_yellow")
    config = tyro.extras.subcommand_cli_from_dict(SUBCOMMANDS, description=__doc__)
    try:
        run(config)
    except ProcessError as error:
        print(f"fluonerf-process: error: {error}", file=sys.stderr, flush=True)
        sys.exit(2)


if __name__ == "__main__":
    entrypoint()
