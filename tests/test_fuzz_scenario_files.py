"""Property-based fuzzing of the scenario-file parser (``vrimit_tui/scenario/spec.py``).

The real files of ``scenarios/*.toml`` are mutated as text (lines dropped, duplicated or cut,
characters inserted) and as data (any value put in any place, keys dropped or added, tables
turned into lists), and random text is read too: ``load_scenario`` returns a scenario or raises
``ScenarioError``, never anything else, and an accepted scenario has its checked fields in range.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from vrimit_tui.scenario.predicates import NAMES
from vrimit_tui.scenario.spec import (
    FAULT_KINDS,
    FORMATS,
    PATHS,
    SCREENS,
    STEP_KINDS,
    TASKS,
    Scenario,
    ScenarioError,
    load_scenario,
)

SCALE = float(os.environ.get("VRIMIT_FUZZ_SCALE", "1"))
"""Examples per test times this; at 1 (CI) the examples are fixed. A longer campaign:
``VRIMIT_FUZZ_SCALE=20 python -m pytest tests/test_fuzz_scenario_files.py``."""
SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml"))
TEXTS = [path.read_text(encoding="utf-8") for path in SCENARIOS]


def fuzz(examples: int) -> settings:
    return settings(max_examples=round(examples * SCALE), derandomize=SCALE == 1, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def folder() -> Iterator[Path]:
    """Where the mutated files are written: beside a copy of the scenarios' fixtures, so that a
    ``store = "fixtures/…"`` that survives a mutation still names a real folder."""
    with tempfile.TemporaryDirectory(prefix="vrimit-fuzz-scenarios-") as tmp:
        root = Path(tmp)
        fixtures = SCENARIOS[0].parent / "fixtures"
        if fixtures.is_dir():
            (root / "fixtures").symlink_to(fixtures, target_is_directory=True)
        yield root


def check_load(folder: Path, text: str | bytes) -> Scenario | None:
    """Load ``text`` as a scenario file: a scenario (checked), or None after a ScenarioError."""
    path = folder / "fuzzed.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8", "surrogatepass"))
    try:
        scenario = load_scenario(path)
    except ScenarioError as exc:
        assert str(path) in str(exc)  # every message names the file
        event(f"refused: {_where(str(exc), path)}")
        return None
    event("accepted")
    assert scenario.steps and scenario.app.task in TASKS and scenario.hand.path in PATHS
    assert scenario.hand.format in FORMATS and math.isfinite(scenario.timeout_s)
    for step in scenario.steps:
        assert step.kind in STEP_KINDS
        if step.kind == "screen":
            assert step.name in SCREENS
        if step.fault is not None:
            assert step.fault.kind in FAULT_KINDS and math.isfinite(step.fault.seconds)
    return scenario


def _where(message: str, path: Path) -> str:
    rest = message.removeprefix(f"{path}: ")
    return re.sub(r"\[\d+\]", "[i]", rest.split(":", 1)[0])[:40]


def test_every_real_scenario_file_loads(folder: Path) -> None:
    assert len(TEXTS) >= 9
    for text in TEXTS:
        (folder / "fuzzed.toml").write_text(text, encoding="utf-8")
        assert load_scenario(folder / "fuzzed.toml").steps


# -- text mutations -------------------------------------------------------------------------------

NASTY = ["\x00", "\ufeff", "\\", '"', "'''", '"""', "[", "]", "[[", "]]", "=", "#", "\n", "\r", "\t", "{", "}",
         ",", "nan", "inf", "-inf", "1e999", "0x7f", "true", "1979-05-27T07:32:00Z", "é", "\udc80", "[" * 2000]


@st.composite
def text_mutations(draw: st.DrawFn) -> str:
    lines = draw(st.sampled_from(TEXTS)).split("\n")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["drop", "duplicate", "cut", "insert", "swap"]))
        row = draw(st.integers(0, len(lines) - 1))
        if op == "drop" and len(lines) > 1:
            del lines[row]
        elif op == "duplicate":
            lines.insert(row, lines[row])
        elif op == "cut":
            lines[row] = lines[row][: draw(st.integers(0, len(lines[row])))]
        elif op == "insert":
            pos = draw(st.integers(0, len(lines[row])))
            piece = draw(st.sampled_from(NASTY) | st.text(max_size=6))
            lines[row] = lines[row][:pos] + piece + lines[row][pos:]
        else:
            other = draw(st.integers(0, len(lines) - 1))
            lines[row], lines[other] = lines[other], lines[row]
    return "\n".join(lines)


@fuzz(200)
@given(text=text_mutations())
def test_text_mutations_of_real_files_raise_only_scenario_error(folder: Path, text: str) -> None:
    check_load(folder, text)


@fuzz(100)
@given(data=st.binary(max_size=400) | st.text(max_size=400).map(str.encode))
@example(data=b"x = " + b"[" * 5000)  # found by the text mutations: tomllib recursed past Python's limit
@example(data=b"x = " + b"{a = " * 3000)
def test_random_bytes_raise_only_scenario_error(folder: Path, data: bytes) -> None:
    check_load(folder, data)


# -- data mutations -------------------------------------------------------------------------------


def toml_value(value: Any) -> str:
    """``value`` as a TOML value (inline tables and arrays, so one writer covers every shape)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{toml_string(k)} = {toml_value(v)}" for k, v in value.items()) + "}"


def toml_string(text: str) -> str:
    """A TOML basic string: json's escapes are TOML's, once astral characters stay unescaped and DEL is."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_document(table: dict[str, Any]) -> str:
    return "".join(f"{toml_string(k)} = {toml_value(v)}\n" for k, v in table.items())


KNOWN_KEYS = sorted({"name", "description", "timeout_s", "app", "hand", "steps", "task", "rate_hz", "store", "size",
                     "refresh_hz", "first_seed", "operator", "manual_clutch", "path", "format", "transport",
                     "noise_mm", "dropout_prob", "dropout_ms", "faults", "kind", "seconds", "at_s", *STEP_KINDS})
WORDS = [*TASKS, *PATHS, *FORMATS, *SCREENS, *FAULT_KINDS, "udp", "tcp", "play", "rest", "fresh", "fixtures",
         "shot.svg", "../x.svg", "engaged", "pairs >= 3", "not tracked and drops.malformed > 0",
         "wire == \"hts\"", "pairs >=", "and", "", *list(NAMES)[:12]]
scalars = (st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats() | st.sampled_from(WORDS)
           | st.text(max_size=12))
values = st.recursive(scalars, lambda children: st.lists(children, max_size=4)
                      | st.dictionaries(st.sampled_from(KNOWN_KEYS) | st.text(max_size=6), children, max_size=3),
                      max_leaves=12)


def _places(node: Any, path: tuple = ()) -> Iterator[tuple]:
    yield path
    if isinstance(node, dict):
        for key, child in node.items():
            yield from _places(child, (*path, key))
    elif isinstance(node, list):
        for i, child in enumerate(node):
            yield from _places(child, (*path, i))


def _parent(doc: Any, path: tuple) -> Any:
    for step in path[:-1]:
        doc = doc[step]
    return doc


@fuzz(300)
@given(which=st.integers(0, len(TEXTS) - 1), data=st.data())
def test_any_value_in_any_place_raises_only_scenario_error(folder: Path, which: int, data) -> None:
    doc = tomllib.loads(TEXTS[which])
    for _ in range(data.draw(st.integers(1, 3))):
        places = [p for p in _places(doc) if p]
        if not places:
            break
        path = data.draw(st.sampled_from(places))
        parent, last = _parent(doc, path), path[-1]
        op = data.draw(st.sampled_from(["replace", "replace", "delete", "add", "wrap"]))
        if op == "replace":
            parent[last] = data.draw(values)
        elif op == "delete":
            del parent[last]
        elif op == "add" and isinstance(parent, dict):
            parent[data.draw(st.sampled_from(KNOWN_KEYS))] = data.draw(values)
        elif op == "wrap":
            parent[last] = [parent[last]]
    check_load(folder, toml_document(doc))
