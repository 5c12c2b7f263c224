"""The suite's own rules (tests/conftest.py): a skip under CI=true fails; the tier table (tests/tiers.py) names
real files."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from tiers import MARKS_BY_FILE, TIERS

TESTS = Path(__file__).resolve().parent

SKIPPING = """
import pytest

def test_needs_a_tool_that_is_missing():
    pytest.skip("the frobnicator is not installed")

def test_holds():
    assert True
"""


def _run_inner(folder: Path, ci: str | None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "CI"} | {"PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1"}
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(folder)], cwd=folder, env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.subprocess
def test_a_skip_fails_under_ci_and_stays_a_skip_elsewhere(tmp_path: Path) -> None:
    for helper in ("conftest.py", "tiers.py"):
        shutil.copy(TESTS / helper, tmp_path / helper)
    (tmp_path / "test_inner.py").write_text(SKIPPING)
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n" + "".join(f"    {m}\n" for m in (*TIERS, "fast")))
    ci = _run_inner(tmp_path, "true")
    assert ci.returncode == 1, ci.stdout + ci.stderr
    assert "1 failed, 1 passed" in ci.stdout and "skipped in CI (the frobnicator is not installed)" in ci.stdout
    here = _run_inner(tmp_path, None)
    assert here.returncode == 0 and "1 passed, 1 skipped" in here.stdout, here.stdout + here.stderr


def test_the_tier_table_names_files_that_exist_and_tiers_that_are_registered(pytestconfig: pytest.Config) -> None:
    assert not [name for name in MARKS_BY_FILE if not (TESTS / name).is_file()]
    registered = {line.split(":")[0] for line in pytestconfig.getini("markers")}
    assert {*TIERS, "fast"} <= registered
    assert {tier for marks in MARKS_BY_FILE.values() for tier in marks} <= set(TIERS)
