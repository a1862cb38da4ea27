"""Synthetic fluorescent scenes rendered exactly under any light spectrum (``fluonerf-synth``)."""

from fluonerf_ns.synth.config import SynthConfig
from fluonerf_ns.synth.generate import GENERATOR_VERSION, SynthSetup, generate

__all__ = ["GENERATOR_VERSION", "SynthConfig", "SynthSetup", "generate"]
