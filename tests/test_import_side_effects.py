"""Importing the plugin (nerfstudio does it on every ns-* command) changes nothing outside it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

PROBE = r"""
import json, os, sys
from importlib import import_module
from importlib.metadata import entry_points

import torch
import nerfstudio.plugins.types  # what nerfstudio itself imports before the plugins

def state():
    cache = os.environ["XDG_CACHE_HOME"]
    home_cache = os.path.join(os.environ["HOME"], ".cache")
    return {
        "path": os.environ["PATH"],
        "cache": sorted(os.listdir(cache)),
        "home_cache": sorted(os.listdir(home_cache)) if os.path.isdir(home_cache) else None,
        "safe_globals": sorted(map(str, torch.serialization.get_safe_globals())),
    }

before = state()
import fluonerf_ns
modules = sorted({ep.value.split(":")[0] for group in ("nerfstudio.method_configs", "nerfstudio.dataparser_configs")
                  for ep in entry_points(group=group) if ep.value.startswith("fluonerf_ns")})
for name in modules:
    import_module(name)
print(json.dumps({"before": before, "after": state(), "modules": modules}))
"""


def test_importing_the_plugin_leaves_path_cache_and_torch_allowlist_alone(tmp_path):
    home, cache, bin_dir = tmp_path / "home", tmp_path / "cache", tmp_path / "bin"
    for folder in (home, cache, bin_dir):
        folder.mkdir()
    env = dict(os.environ, HOME=str(home), XDG_CACHE_HOME=str(cache), PATH=str(bin_dir))
    result = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, cwd=Path(__file__).parents[1])
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    # every registered entry point was imported (the plugin as nerfstudio loads it)
    assert "fluonerf_ns.method_configs.fluonerf_configs" in report["modules"]
    assert "fluonerf_ns.method_configs.baseline_configs" in report["modules"]
    assert report["after"] == report["before"]
    assert report["after"]["path"] == str(bin_dir)  # no ffmpeg folder prepended
    assert "fluonerf_ns" not in report["after"]["cache"] and report["after"]["home_cache"] is None  # no ffmpeg link
    assert not any("numpy" in name for name in report["after"]["safe_globals"])  # no checkpoint allowlist
