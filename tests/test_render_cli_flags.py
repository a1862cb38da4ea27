"""fluonerf-render's repeated list flags: tyro keeps only the last occurrence, the entrypoint gathers them all."""

from __future__ import annotations

import tyro

from fluonerf_ns.render.cli import Commands, gather_repeated_flags


def _lights(args):
    command = tyro.cli(Commands, args=gather_repeated_flags(args))
    return command.light, command.light_sweep


def test_repeated_light_flags_are_gathered_as_one_list():
    base = ["spiral", "--load-config", "run/config.yml"]
    documented = _lights(base + ["--light", "D65", "--light", "led:405"])
    assert documented == (["D65", "led:405"], [])
    assert _lights(base + ["--light", "D65", "led:405"]) == documented
    # with other flags between, '=' forms, negative coefficients and sweeps
    assert _lights(base + ["--light=D65", "--seconds", "2", "--light", "-0.1,0.6,0.5", "A", "--light-sweep", "led:380:700",
                           "--light-sweep=blackbody:2000:9000"]) == (["D65", "-0.1,0.6,0.5", "A"], ["led:380:700", "blackbody:2000:9000"])


def test_without_gathering_tyro_would_keep_only_the_last_light():
    # the behaviour the gathering exists for: if tyro ever appends repeated flags itself, this fails and the helper can go
    command = tyro.cli(Commands, args=["spiral", "--load-config", "run/config.yml", "--light", "D65", "--light", "led:405"])
    assert command.light == ["led:405"]


def test_spiral_around_a_generated_camera_stays_upright():
    """The synthetic rig's cameras (world z up) seen from the front and from the side: every spiral pose keeps
    its x axis horizontal and its up axis upward; nerfstudio's own spiral rolls them."""
    import numpy as np
    import torch

    from nerfstudio.cameras.camera_paths import get_spiral_path
    from nerfstudio.cameras.cameras import Cameras

    from fluonerf_ns.render.spiral import upright_spiral_path
    from fluonerf_ns.synth.cameras import look_at

    for eye in ((0.0, -3.0, 1.2), (3.0, 0.0, 1.2)):
        c2w = torch.tensor(look_at(np.array(eye), np.zeros(3))[:3, :4], dtype=torch.float32)
        camera = Cameras(camera_to_worlds=c2w[None], fx=50.0, fy=50.0, cx=32.0, cy=32.0, width=64, height=64)
        ours = upright_spiral_path(camera, steps=12, radius=0.3).camera_to_worlds
        assert ours.shape == (12, 3, 4)
        assert ours[:, 2, 0].abs().max() < 1e-5  # camera x axis horizontal
        assert ours[:, 2, 1].min() > 0.5  # camera up axis upward
        theirs = get_spiral_path(camera, steps=12, radius=0.3).camera_to_worlds
        assert theirs[:, 2, 1].min() < 0.5 or theirs[:, 2, 0].abs().max() > 0.5
        torch.testing.assert_close(ours[:, :, 3], theirs[:, :, 3])  # the same positions
