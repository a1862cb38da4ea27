"""``fluonerf-synth``: render a synthetic fluorescent scene into a fluonerf data set.

Examples::

    fluonerf-synth --scene pumpkin --rig display --resolution 128 --output-dir data/pumpkin
    fluonerf-synth --scene cube-and-ball --rig lightstage --protocol all --baselines
    fluonerf-synth --scene brighteners --bispectral-dir ../shared/data/bispectral
"""

from __future__ import annotations

import time

import tyro

from fluonerf_ns.synth.config import SynthConfig
from fluonerf_ns.synth.generate import generate


def main(config: SynthConfig) -> None:
    started = time.perf_counter()
    out = generate(config)
    print(f"wrote {out} in {time.perf_counter() - started:.1f} s")


def entrypoint() -> None:
    """Entry point of the ``fluonerf-synth`` console script."""
    tyro.extras.set_accent_color("bright_yellow")
    main(tyro.cli(SynthConfig))


if __name__ == "__main__":
    entrypoint()
