"""Scenario files: TOML that names the app's configuration, the hand source and its faults, and the steps.

Everything is checked before anything runs: an unknown key, a step of no known kind, an unknown
screen or predicate name, or a value of the wrong type is a ``ScenarioError`` that names the file,
the key (``steps[3].wiat``) and what was expected. The format is documented in docs/scenarios.md.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vrimit_tui.errors import VrimitError
from vrimit_tui.hand.protocol import FORMAT_NAMES, TCP_DEFAULT_FORMAT, TCP_FORMAT_NAMES
from vrimit_tui.hand.synthetic import PATH_NAMES
from vrimit_tui.scenario.predicates import Predicate, parse_predicate
from vrimit_tui.tasks.registry import TASK_NAMES

TASKS = TASK_NAMES
PATHS = ("operator", "task", *PATH_NAMES)
"""``operator``: the task's scripted operator, played per episode by ``hand = "play"`` steps; ``task``:
the app's own synthetic operator (``vrimit --synthetic``), which starts each episode by itself; the
others: a ``vrimit send`` path that runs from the start."""
HAND_ACTIONS = ("play", "rest")
FORMATS = FORMAT_NAMES
TRANSPORTS = ("udp", "tcp")
FAULT_KINDS = ("garbage", "silence", "second_sender")
SCREENS = ("teleop", "demos", "jobs", "results")
"""Screens a ``screen`` step can name (the operator app's screens add theirs here)."""
STEP_KINDS = ("press", "type", "wait", "assert", "screenshot", "sleep", "screen", "fault", "hand")


class ScenarioError(VrimitError):
    """A scenario file that cannot run as written (exit status 2, like a bad command line)."""

    exit_status = 2
    title = "Invalid scenario"


@dataclass(frozen=True, slots=True)
class AppSpec:
    """``[app]``: the app's configuration."""

    task: str = "reach"
    rate_hz: float = 500.0
    store: str = "fresh"
    """``fresh`` (an empty temporary store) or a path, relative to the file, of a store to copy."""
    size: tuple[int, int] = (80, 24)
    """Terminal columns and rows."""
    refresh_hz: float = 20.0
    first_seed: int = 0
    operator: str = "scenario"
    manual_clutch: bool = False


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """One ``[[hand.faults]]`` entry, or a ``fault`` step: something done to the hand stream."""

    kind: str
    """``garbage`` (malformed datagrams), ``silence`` (the sender pauses), ``second_sender``."""
    seconds: float
    """How long it lasts [s]."""
    at_s: float = 0.0
    """When it starts, seconds after the app is up (``[[hand.faults]]`` only; a step starts it at once)."""
    rate_hz: float = 200.0
    """Datagrams per second (``garbage``)."""


@dataclass(frozen=True, slots=True)
class HandSpec:
    """``[hand]``: the synthetic hand that drives the app (a real ``vrimit send`` over loopback)."""

    path: str = "circle"
    format: str = "binary"
    transport: str = "udp"
    rate_hz: float = 90.0
    noise_mm: float = 1.0
    dropout_prob: float = 0.0
    dropout_ms: float = 100.0
    faults: tuple[FaultSpec, ...] = ()


@dataclass(frozen=True, slots=True)
class Step:
    """One step; ``kind`` says which of the other fields matter."""

    index: int
    kind: str
    keys: tuple[str, ...] = ()
    text: str = ""
    predicate: Predicate | None = None
    timeout_s: float = 10.0
    seconds: float = 0.0
    name: str = ""
    fault: FaultSpec | None = None

    def describe(self) -> str:
        if self.kind == "press":
            return f"press {' '.join(self.keys)}"
        if self.kind == "type":
            return f"type {self.text!r}"
        if self.kind in ("wait", "assert"):
            suffix = f" (within {self.timeout_s:g} s)" if self.kind == "wait" else ""
            return f"{self.kind} {self.predicate.source if self.predicate else ''}{suffix}"
        if self.kind == "sleep":
            return f"sleep {self.seconds:g} s"
        if self.kind == "hand":
            return f"hand {self.name}"
        if self.kind == "fault" and self.fault is not None:
            return f"fault {self.fault.kind} for {self.fault.seconds:g} s"
        return f"{self.kind} {self.name}"


@dataclass(frozen=True, slots=True)
class Scenario:
    """A parsed, checked scenario file."""

    path: Path
    name: str
    description: str
    timeout_s: float
    app: AppSpec
    hand: HandSpec
    steps: tuple[Step, ...] = field(default_factory=tuple)


_TOP = {"name", "description", "timeout_s", "app", "hand", "steps"}
_APP = {"task", "rate_hz", "store", "size", "refresh_hz", "first_seed", "operator", "manual_clutch"}
_HAND = {"path", "format", "transport", "rate_hz", "noise_mm", "dropout_prob", "dropout_ms", "faults"}
_FAULT = {"kind", "seconds", "at_s", "rate_hz"}
_STEP_FIELDS = {"press": set(), "type": set(), "wait": {"timeout_s"}, "assert": set(), "screenshot": set(),
                "sleep": set(), "screen": set(), "fault": {"seconds", "rate_hz"}, "hand": set()}


class _Reader:
    """Typed access to one TOML table, with errors that say where."""

    def __init__(self, path: Path, where: str, table: Any, allowed: set[str]) -> None:
        self.path, self.where = path, where
        if not isinstance(table, dict):
            self.fail(f"must be a table, got {type(table).__name__}")
        unknown = sorted(set(table) - allowed)
        if unknown:
            self.fail(f"unknown key {unknown[0]!r}; expected one of {', '.join(sorted(allowed))}",
                      key=unknown[0])
        self.table = table

    def fail(self, message: str, key: str | None = None) -> None:
        at = f"{self.where}.{key}" if key and self.where else (key or self.where or "the top level")
        raise ScenarioError(f"{self.path}: {at}: {message}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any) -> Any:
        if key not in self.table:
            return default
        value = self.table[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        ok = isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if not ok:
            names = " or ".join(k.__name__ for k in kinds)
            self.fail(f"expected {names}, got {value!r}", key=key)
        return value

    def number(self, key: str, default: float, lo: float, hi: float) -> float:
        value = self.get(key, float, default)
        if not (math.isfinite(value) and lo <= value <= hi):
            self.fail(f"expected a number in [{lo:g}, {hi:g}], got {value!r}", key=key)
        return value

    def choice(self, key: str, choices: tuple[str, ...], default: str) -> str:
        value = self.get(key, str, default)
        if value not in choices:
            self.fail(f"expected one of {', '.join(choices)}, got {value!r}", key=key)
        return value


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; ScenarioError (naming the file and key) for anything wrong."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read it: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise ScenarioError(f"{path}: not valid TOML: arrays or tables nested too deeply") from None
    top = _Reader(path, "", data, _TOP)
    name = top.get("name", str, path.stem)
    steps_raw = top.get("steps", list, None)
    if not steps_raw:
        top.fail("a scenario needs at least one [[steps]] entry", key="steps")
    hand = _hand(path, top.get("hand", dict, {}))
    steps = tuple(_step(path, i, raw) for i, raw in enumerate(steps_raw))
    for step in steps:
        if step.kind == "hand" and hand.path != "operator":
            raise ScenarioError(f'{path}: steps[{step.index}].hand: only the scripted operator (hand.path = '
                                f'"operator") plays episodes; this hand follows path {hand.path!r}')
    return Scenario(path=path, name=name, description=top.get("description", str, ""),
                    timeout_s=top.number("timeout_s", 120.0, 1.0, 3600.0), app=_app(path, top.get("app", dict, {})),
                    hand=hand, steps=steps)


def _app(path: Path, table: dict) -> AppSpec:
    r = _Reader(path, "app", table, _APP)
    size = r.get("size", list, [80, 24])
    if len(size) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and 20 <= v <= 400 for v in size):
        r.fail(f"expected [columns, rows], each an integer in [20, 400], got {size!r}", key="size")
    first_seed = r.get("first_seed", int, 0)
    if not 0 <= first_seed < 1_000_000:
        r.fail(f"expected a demo seed in [0, 1000000), got {first_seed}", key="first_seed")
    store = r.get("store", str, "fresh")
    if store != "fresh" and not (path.parent / store).is_dir():
        r.fail(f"expected 'fresh' or a store folder relative to the file; {path.parent / store} is not one",
               key="store")
    return AppSpec(
        task=r.choice("task", TASKS, "reach"), rate_hz=r.number("rate_hz", 500.0, 100.0, 2000.0), store=store,
        size=(size[0], size[1]), refresh_hz=r.number("refresh_hz", 20.0, 1.0, 30.0), first_seed=first_seed,
        operator=r.get("operator", str, "scenario"), manual_clutch=r.get("manual_clutch", bool, False),
    )


def _hand(path: Path, table: dict) -> HandSpec:
    r = _Reader(path, "hand", table, _HAND)
    faults = tuple(_fault(path, f"hand.faults[{i}]", raw, timed=True)
                   for i, raw in enumerate(r.get("faults", list, [])))
    transport = r.choice("transport", TRANSPORTS, "udp")
    path_name = r.choice("path", PATHS, "circle")
    if path_name == "operator" and any(k in r.table for k in ("dropout_prob", "dropout_ms")):
        r.fail("the scripted operator has no dropouts; use a silence fault", key="dropout_prob")
    fmt = r.choice("format", FORMATS, TCP_DEFAULT_FORMAT if transport == "tcp" else "binary")
    if transport == "tcp" and fmt not in TCP_FORMAT_NAMES:
        r.fail(f"over tcp the hand sends newline-framed lines: format must be one of {', '.join(TCP_FORMAT_NAMES)}",
               key="format")
    if transport == "tcp" and any(f.kind == "garbage" for f in faults):
        r.fail("garbage faults are UDP datagrams; this hand uses tcp", key="faults")
    return HandSpec(
        path=path_name, format=fmt, transport=transport,
        rate_hz=r.number("rate_hz", 90.0, 30.0, 120.0), noise_mm=r.number("noise_mm", 1.0, 0.0, 50.0),
        dropout_prob=r.number("dropout_prob", 0.0, 0.0, 1.0), dropout_ms=r.number("dropout_ms", 100.0, 0.0, 10_000.0),
        faults=faults,
    )


def _fault(path: Path, where: str, table: Any, *, timed: bool) -> FaultSpec:
    r = _Reader(path, where, table, _FAULT if timed else _FAULT - {"at_s"})
    if "kind" not in r.table or "seconds" not in r.table:
        r.fail("a fault needs a kind and seconds")
    return FaultSpec(kind=r.choice("kind", FAULT_KINDS, "garbage"), seconds=r.number("seconds", 1.0, 0.01, 600.0),
                     at_s=r.number("at_s", 0.0, 0.0, 3600.0), rate_hz=r.number("rate_hz", 200.0, 1.0, 20_000.0))


def _step(path: Path, index: int, table: Any) -> Step:
    where = f"steps[{index}]"
    if not isinstance(table, dict):
        raise ScenarioError(f"{path}: {where}: must be a table, got {type(table).__name__}")
    kinds = [k for k in STEP_KINDS if k in table]
    if len(kinds) != 1:
        found = ", ".join(kinds) if kinds else "none of them"
        unknown = sorted(set(table) - set(STEP_KINDS) - {"timeout_s", "seconds", "rate_hz"})
        hint = f" (unknown key {unknown[0]!r})" if unknown else ""
        raise ScenarioError(f"{path}: {where}: a step has exactly one of {', '.join(STEP_KINDS)}; "
                            f"found {found}{hint}")
    kind = kinds[0]
    r = _Reader(path, where, table, {kind} | _STEP_FIELDS[kind])
    if kind == "press":
        keys = r.get("press", (list, str), [])
        keys = [keys] if isinstance(keys, str) else keys
        if not keys or not all(isinstance(k, str) and k for k in keys):
            r.fail("expected a key name or a list of key names", key="press")
        return Step(index, kind, keys=tuple(keys))
    if kind == "type":
        return Step(index, kind, text=r.get("type", str, ""))
    if kind in ("wait", "assert"):
        source = r.get(kind, str, "")
        try:
            predicate = parse_predicate(source)
        except ValueError as exc:
            r.fail(str(exc), key=kind)
        return Step(index, kind, predicate=predicate, timeout_s=r.number("timeout_s", 10.0, 0.1, 600.0))
    if kind == "sleep":
        return Step(index, kind, seconds=r.number("sleep", 1.0, 0.0, 600.0))
    if kind == "screen":
        screen = r.choice("screen", SCREENS, "teleop")
        return Step(index, kind, name=screen)
    if kind == "hand":
        return Step(index, kind, name=r.choice("hand", HAND_ACTIONS, "play"))
    if kind == "screenshot":
        name = r.get("screenshot", str, "")
        if not name.endswith(".svg") or "/" in name or "\\" in name:
            r.fail(f"expected a file name ending in .svg, got {name!r}", key="screenshot")
        return Step(index, kind, name=name)
    fault = _fault(path, where, {"kind": r.get("fault", str, ""), **{k: v for k, v in table.items() if k != "fault"}},
                   timed=False)
    return Step(index, kind, fault=fault)
