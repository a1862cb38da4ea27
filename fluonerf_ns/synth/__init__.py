"""Synthetic fluorescent scenes rendered exactly under any light spectrum (``fluonerf-synth``).

Python API::

    from fluonerf_ns.synth import SynthConfig, SynthSetup, generate

    out = generate(SynthConfig(scene="pumpkin", rig="display", resolution=64, output_dir=Path("data/p")))
    setup = SynthSetup.from_dataset(out)                       # the same scene, rig, cameras, exposure
    image = setup.render_image("test_v000", named_light("D65"))  # exact [H, W, 3], data-set units
    view = setup.render("test_v000")                           # ViewRender: view.image(L) for any L, fast
"""

from fluonerf_ns.synth.cameras import PinholeCamera, look_at, make_camera
from fluonerf_ns.synth.config import SynthConfig
from fluonerf_ns.synth.generate import GENERATOR_VERSION, SynthSetup, generate
from fluonerf_ns.synth.render import SceneRaycaster, ViewRender, render_view, scene_transfer
from fluonerf_ns.synth.rigs import EmitterSet, Rig, RigLight, build_rig, display_rig, lightstage_rig
from fluonerf_ns.synth.scenes import SCENE_NAMES, MaterialLibrary, Scene, build_scene, flat_patch_scene

__all__ = [
    "EmitterSet",
    "GENERATOR_VERSION",
    "MaterialLibrary",
    "PinholeCamera",
    "Rig",
    "RigLight",
    "SCENE_NAMES",
    "Scene",
    "SceneRaycaster",
    "SynthConfig",
    "SynthSetup",
    "ViewRender",
    "build_rig",
    "build_scene",
    "display_rig",
    "flat_patch_scene",
    "generate",
    "lightstage_rig",
    "look_at",
    "make_camera",
    "render_view",
    "scene_transfer",
]
