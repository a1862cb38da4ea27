"""The rules CI relies on: missing shared data fails under CI=true (skips elsewhere); hypothesis is
derandomised under CI=true."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.shared_data import in_ci, require_shared_files

ROOT = Path(__file__).resolve().parents[1]


def test_missing_shared_data_fails_in_ci_and_skips_elsewhere(tmp_path, monkeypatch):
    missing = tmp_path / "no-shared-data"
    monkeypatch.setenv("FLUONERF_SHARED_DATA", str(missing))
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match=r"shared test data missing: no \*\.BFC under .*no-shared-data.*CI=true requires it"):
        require_shared_files("bispectral", "*.BFC")
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception, match=r"shared test data missing: no \*\.BFC under .*no-shared-data"):
        require_shared_files("bispectral", "*.BFC")
    # present files are returned, sorted
    (missing / "bispectral").mkdir(parents=True)
    for name in ("B.BFC", "A.BFC"):
        (missing / "bispectral" / name).write_text("")
    assert [p.name for p in require_shared_files("bispectral", "*.BFC")] == ["A.BFC", "B.BFC"]


@pytest.mark.parametrize("value, expected", [("true", True), ("TRUE", True), ("1", True), ("yes", True), ("", False), ("false", False), ("0", False)])
def test_ci_is_read_from_the_environment(value, expected):
    assert in_ci({"CI": value}) is expected


# a @settings-decorated property test, as the project writes them; prints its settings and what it drew
_PROBE = """
import json, tests.conftest
from hypothesis import given, settings, strategies as st
drawn = []
@settings(max_examples=8, deadline=None)
@given(st.binary(min_size=8, max_size=8))
def probe(value):
    drawn.append(value.hex())
probe()
used = probe._hypothesis_internal_use_settings
print(json.dumps({"derandomize": used.derandomize, "database": repr(used.database), "drawn": drawn}))
"""


def _probe(tmp_path: Path, ci) -> dict:
    """Run the probe in a fresh interpreter with CI=``ci`` (None: unset)."""
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env.update({"PYTHONPATH": str(ROOT), **({} if ci is None else {"CI": ci})})
    tmp_path.mkdir(exist_ok=True)
    result = subprocess.run(  # cwd: a dev-profile example database lands in tmp_path, not the repository
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_property_tests_draw_the_same_examples_every_ci_run(tmp_path):
    first, second = _probe(tmp_path / "ci1", "true"), _probe(tmp_path / "ci2", "true")
    assert first["derandomize"] is True and first["database"] == "None"
    assert len(first["drawn"]) == 8 and first["drawn"] == second["drawn"]
    # developers explore: random draws, differing between runs, with an example database; also with
    # CI=false, for which hypothesis on its own would load its derandomised "ci" profile
    unset, false = _probe(tmp_path / "dev1", None), _probe(tmp_path / "dev2", "false")
    for explore in (unset, false):
        assert explore["derandomize"] is False and explore["database"] != "None"
    assert unset["drawn"] != false["drawn"]


def test_the_projects_property_tests_use_the_loaded_profile():
    """The settings objects of tests/test_fitting_properties.py are made after conftest loaded the
    profile, so they inherit its derandomize and database (under CI=true: True and None)."""
    from hypothesis import settings

    import tests.test_fitting_properties as properties

    tests = [f for f in vars(properties).values() if callable(f) and hasattr(f, "_hypothesis_internal_use_settings")]
    assert len(tests) >= 4
    for test in tests:
        used = test._hypothesis_internal_use_settings
        assert used.derandomize is settings.default.derandomize, test.__name__
        assert (used.database is None) == (settings.default.database is None), test.__name__
    assert settings.default.derandomize is in_ci()
