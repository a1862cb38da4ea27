"""Test-wide settings: property tests are deterministic in CI and exploratory on a developer's machine."""

from __future__ import annotations

from hypothesis import settings

from tests.shared_data import in_ci

# Both profiles derive from hypothesis' "default", not from the current settings: hypothesis itself
# loads its own "ci" profile whenever a CI variable is merely present (CI=false, GITHUB_ACTIONS, ...),
# which a profile made without a parent would silently inherit.
_DEFAULT = settings.get_profile("default")
# CI must never go red by chance: the same examples every run, no example database carried between
# runs, and no deadline (a loaded 2-core machine is slow at random).
settings.register_profile("ci", _DEFAULT, derandomize=True, database=None, deadline=None, print_blob=True)
settings.register_profile("dev", _DEFAULT, print_blob=True)
settings.load_profile("ci" if in_ci() else "dev")
