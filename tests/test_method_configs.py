"""Every registered fluonerf method: the viewer binds 127.0.0.1 unless the user opens it on purpose."""

from __future__ import annotations

import copy
from importlib.metadata import entry_points

import pytest
import tyro
from nerfstudio.engine.trainer import TrainerConfig

from fluonerf_ns.method_configs.baseline_configs import ALL_CONFIGS


def _registered():
    return {ep.name: ep for ep in entry_points(group="nerfstudio.method_configs") if ep.name.startswith("fluonerf")}


def test_every_method_is_registered_and_in_all_configs():
    assert set(_registered()) == set(ALL_CONFIGS)


@pytest.mark.parametrize("name", sorted(ALL_CONFIGS))
def test_viewer_listens_on_localhost_by_default(name):
    """nerfstudio's ViewerConfig binds 0.0.0.0 (every interface); its viewer has no authentication and
    its render panel writes camera-path files, so ours bind 127.0.0.1."""
    specification = _registered()[name].load()
    assert specification.config.viewer.websocket_host == "127.0.0.1"
    assert ALL_CONFIGS[name].viewer.websocket_host == "127.0.0.1"


def test_the_viewer_host_can_be_opened_on_purpose():
    default = ALL_CONFIGS["fluonerf-cpu"]
    parsed = tyro.cli(TrainerConfig, default=copy.deepcopy(default), args=[])
    assert parsed.viewer.websocket_host == "127.0.0.1"
    opened = tyro.cli(TrainerConfig, default=copy.deepcopy(default), args=["--viewer.websocket-host", "0.0.0.0"])
    assert opened.viewer.websocket_host == "0.0.0.0"
