"""Scenario files: bad ones are refused before anything runs, with the file, the key and what was expected;
a failing run says which step failed and what it last saw; the reports are well formed."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from vrimit_tui.scenario.predicates import parse_predicate
from vrimit_tui.scenario.spec import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
GOOD = """
name = "tiny"
[app]
task = "reach"
[hand]
path = "circle"
[[steps]]
wait = "engaged"
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(("text", "message"), [
    ("name = 'x'\n[[steps]]\nwiat = 'engaged'\n", r"steps\[0\]: a step has exactly one of .*unknown key 'wiat'"),
    ("name = 'x'\n[app]\ntask = 'stack'\n[[steps]]\nsleep = 1\n", r"app\.task: expected one of reach, pick_place"),
    ("name = 'x'\n[app]\nrate = 500\n[[steps]]\nsleep = 1\n", r"app\.rate: unknown key 'rate'"),
    ("name = 'x'\n[[steps]]\nwait = 'pairz > 3'\n",
     r"steps\[0\]\.wait: unknown predicate name 'pairz' \(did you mean 'pairs'\?\)"),
    ("name = 'x'\n[[steps]]\nassert = 'last_label > 3'\n", r"steps\[0\]\.assert: last_label is text"),
    ("name = 'x'\n[[steps]]\nscreen = 'settings'\n", r"steps\[0\]\.screen: expected one of teleop"),
    ("name = 'x'\n[[steps]]\nwait = 'engaged'\ntimeout_s = -1\n", r"steps\[0\]\.timeout_s: expected a number in"),
    ("name = 'x'\n[[steps]]\npress = 'r'\nsleep = 2\n", r"steps\[0\]: a step has exactly one of .*found press, sleep"),
    ("name = 'x'\n[hand]\npath = 'circle'\n[[steps]]\nhand = 'play'\n",
     r"steps\[0\]\.hand: only the scripted operator"),
    ("name = 'x'\n[hand]\ntransport = 'tcp'\nformat = 'binary'\n[[steps]]\nsleep = 1\n", r"hand\.format: over tcp"),
    ("name = 'x'\n", r"steps: a scenario needs at least one"),
    ("name = 'x'\n[[steps]]\nwait = 'engaged'\nwait2 = 3\n", r"steps\[0\]\.wait2: unknown key 'wait2'"),
    ("name = 'x'\n[app\ntask = 1\n", r"not valid TOML: .*line 2"),
])
def test_a_bad_file_is_refused_with_the_file_the_key_and_what_was_expected(tmp_path: Path, text: str,
                                                                           message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError, match=message) as err:
        load_scenario(path)
    assert str(path) in err.value.message


def test_every_shipped_scenario_reads_cleanly() -> None:
    files = sorted((REPO / "scenarios").glob("*.toml"))
    assert len(files) >= 7
    names = [load_scenario(f).name for f in files]
    assert len(set(names)) == len(names)


def test_predicates_compare_names_and_refuse_what_cannot_hold() -> None:
    p = parse_predicate("dropped >= garbage_sent and not recording and labels contains 'b'")
    assert p.holds({"dropped": 5, "garbage_sent": 5, "recording": False, "labels": "a,b"})
    assert not p.holds({"dropped": 4, "garbage_sent": 5, "recording": False, "labels": "a,b"})
    assert not p.holds({"dropped": 5, "recording": False, "labels": "a,b"})  # an unknown value never holds
    for bad in ("pairs >= labels", "engaged < true", "pairs", "pairs > 1 or engaged", "pairs > 'x'"):
        with pytest.raises(ValueError):
            parse_predicate(bad)


@pytest.mark.subprocess
def test_the_cli_checks_every_file_before_running_any(tmp_path: Path) -> None:
    good = write(tmp_path, GOOD, "good.toml")
    bad = write(tmp_path, "name = 'x'\n[[steps]]\nwait = 'hand lost'\n", "bad.toml")
    proc = subprocess.run([sys.executable, "-m", "vrimit_tui", "scenario", "run", str(good), str(bad)],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""  # nothing ran
    assert f"{bad}: steps[0].wait:" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.app
def test_a_wait_that_times_out_fails_with_what_it_last_saw(tmp_path: Path) -> None:
    from vrimit_tui.scenario.report import write_junit
    from vrimit_tui.ui.scenario import run_scenario

    path = write(tmp_path, GOOD + "[[steps]]\nwait = 'pairs >= 1'\ntimeout_s = 1\n[[steps]]\nsleep = 1\n")
    result = asyncio.run(run_scenario(load_scenario(path)))
    assert not result.passed
    assert [s.passed for s in result.steps] == [True, False]  # the step after a failure does not run
    failed = result.steps[1]
    assert failed.text == "wait pairs >= 1 (within 1 s)"
    assert "last saw pairs=0" in failed.detail and "engaged=True" in failed.detail and "received=" in failed.detail
    report = tmp_path / "junit.xml"
    write_junit([result], report)
    case = ET.parse(report).getroot().find("testsuite/testcase")
    assert case.get("name") == "tiny" and case.find("failure").get("message").startswith("steps[1] wait pairs")
    assert json.loads(json.dumps(result.to_json()))["steps"][1]["passed"] is False
