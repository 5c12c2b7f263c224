"""pytest collects every scenario file here as a test, so `.ci/run` runs them all through the real app."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from vrimit_tui.scenario.spec import load_scenario


def pytest_collect_file(parent: pytest.Collector, file_path: Path) -> pytest.Collector | None:
    if file_path.suffix == ".toml":
        return ScenarioFile.from_parent(parent, path=file_path)
    return None


class ScenarioFile(pytest.File):
    def collect(self):
        scenario = load_scenario(self.path)  # a bad file fails collection with its message
        yield ScenarioItem.from_parent(self, name=scenario.name, scenario=scenario)


class ScenarioItem(pytest.Item):
    def __init__(self, *, scenario, **kwargs) -> None:
        super().__init__(**kwargs)
        self.scenario = scenario
        for tier in ("app", "engine", "slow"):  # the tiers of tests/conftest.py: the live app over a real engine
            self.add_marker(tier)

    def runtest(self) -> None:
        from vrimit_tui.ui.scenario import run_scenario

        result = asyncio.run(run_scenario(self.scenario))
        if not result.passed:
            raise ScenarioFailed("\n".join(result.lines()))

    def repr_failure(self, excinfo, style=None) -> str:
        if isinstance(excinfo.value, ScenarioFailed):
            return str(excinfo.value)
        return super().repr_failure(excinfo, style=style)

    def reportinfo(self):
        return self.path, None, f"scenario: {self.name}"


class ScenarioFailed(Exception):
    """A scenario step failed; the message is the run's step-by-step report."""
