"""Test-wide settings: property tests are deterministic in CI and exploratory on a developer's machine."""

from __future__ import annotations

import os

from hypothesis import settings

# CI must never go red by chance: the same examples every run, and no example database carried between runs.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI", "").lower() in ("1", "true", "yes") else "dev")
