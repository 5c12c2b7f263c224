"""The suite's tiers and its one rule for CI.

Every test gets the markers of what it runs (``engine``: a real engine, PyBullet and placo, in this process or
another; ``app``: the real Textual app under Pilot; ``subprocess``: a child process the test starts, signals or
kills; ``slow``: longer than a few seconds on a quiet machine for another reason), by its file or by the fixtures
it uses; a test with none of them is ``fast``: pure logic, ``python3 -m pytest -q -m fast`` in under a minute.
Under ``CI=true`` a skipped test is a failure: `.ci/run` installs what every test needs, so a skip there means a
test silently proved nothing.
"""

from __future__ import annotations

import os
import sys

import pytest
from tiers import MARKS_BY_FILE, MARKS_BY_FIXTURE, TIERS

# Some machines (this project's among them) set PYTHONDONTWRITEBYTECODE: then every run compiles and
# assertion-rewrites every test module and vrimit module again, which was half of collecting the suite. The
# suite caches them as Python normally does, in the gitignored __pycache__ folders; the processes it starts
# read those caches too.
sys.dont_write_bytecode = False

FAST_LIMIT_S = 2.0
"""A fast test that runs longer than this belongs in another tier: the end of the run lists any (no failure:
a busy machine stretches every test, and timing is not a test's verdict)."""
_too_slow_for_fast: list[tuple[str, float]] = []


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        marks = set(MARKS_BY_FILE.get(item.path.name, ()))
        for fixture in getattr(item, "fixturenames", ()):
            marks.update(MARKS_BY_FIXTURE.get(fixture, ()))
        for mark in sorted(marks):
            item.add_marker(mark)
        if not any(item.get_closest_marker(tier) for tier in TIERS):
            item.add_marker("fast")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):
    outcome = yield
    report = outcome.get_result()
    if report.when == "call" and report.duration > FAST_LIMIT_S and item.get_closest_marker("fast"):
        _too_slow_for_fast.append((item.nodeid, report.duration))
    if os.environ.get("CI") == "true" and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        reason = reason.removeprefix("Skipped: ")
        report.outcome = "failed"
        report.longrepr = (f"skipped in CI ({reason}); CI runs every test: install what it needs in .ci/run, "
                           f"or make it not need it")


def _scheduling() -> tuple[int, int]:
    nice = os.getpriority(os.PRIO_PROCESS, 0) if os.geteuid() == 0 else 0
    return os.sched_getscheduler(0), nice


@pytest.fixture(autouse=True)
def _the_suite_keeps_its_priority():
    """A test that lowers the suite's own process (a bench run in-process that calls ``lower_priority()``)
    would hand nice 19 and SCHED_BATCH to every engine and command started after it: it fails here, and the
    suite's priority is put back for the tests after it. The nice value is checked as root (CI), where an app
    run by a test can give back the nice 10 it took; a user cannot raise it again, so there only the policy."""
    before = _scheduling()
    yield
    after = _scheduling()
    if after != before:
        os.sched_setscheduler(0, before[0], os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, 0, before[1])
        pytest.fail(f"the test changed the suite's scheduling (policy, nice) from {before} to {after}")


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if _too_slow_for_fast:
        terminalreporter.section(f"fast tests over {FAST_LIMIT_S:g} s: give each its tier (tests/tiers.py or a mark)")
        for nodeid, seconds in sorted(_too_slow_for_fast, key=lambda t: -t[1]):
            terminalreporter.write_line(f"{seconds:6.1f} s  {nodeid}")
