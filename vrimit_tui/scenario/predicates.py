"""Predicates of scenario steps: ``pairs >= 10 and engaged``, ``drops.malformed > 0``, ``last_label == "a"``.

A predicate is clauses joined by ``and``; a clause is ``[not] NAME [OP VALUE]`` with OP one of
``== != < <= > >= contains`` and VALUE a number, ``true``/``false``, a quoted string or another
name of the same type (``dropped == garbage_sent``). Every name is declared in ``NAMES`` with its type, so a misspelt
name or a comparison that cannot be true is an error when the file is read, not a silent pass.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from typing import Any

from vrimit_tui.hand.protocol import DROP_REASONS

NAMES: dict[str, tuple[type, str]] = {
    "engaged": (bool, "the clutch is engaged"),
    "tracked": (bool, "the hand (wrist) is tracked"),
    "fingers_tracked": (bool, "the thumb and index tips are tracked"),
    "recording": (bool, "a demo is being recorded"),
    "has_episode": (bool, "a demo is in memory (recording or stopped, not yet saved)"),
    "pairs": (int, "state-action pairs of the demo in memory"),
    "received": (int, "datagrams received"),
    "accepted": (int, "datagrams accepted"),
    "dropped": (int, "datagrams dropped, all reasons"),
    "unaccounted": (int, "received − accepted − dropped: datagrams no counter explains (0 when every one is)"),
    "garbage_sent": (int, "malformed datagrams the scenario's garbage faults have sent so far"),
    "wire": (str, "wire format of the newest accepted sample (json, binary, hts)"),
    "success_now": (bool, "the task counts as a success right now"),
    "tcp_to_goal_cm": (float, "distance from the TCP to the task's goal [cm]"),
    "object_to_goal_cm": (float, "distance from the task's object to its goal [cm]"),
    "gripper_open": (float, "measured gripper opening, 0 closed … 1 open"),
    "gripper_cmd": (float, "commanded gripper opening"),
    "episode_seed": (int, "seed of the scene in the engine"),
    "on_time": (float, "fraction of the recent ticks that started < 0.5 ms late"),
    "overruns": (int, "ticks whose compute took longer than a period"),
    "latency_p50_ms": (float, "receive→command latency, median of the newest samples [ms]"),
    "latency_p99_ms": (float, "receive→command latency, 99th percentile [ms]"),
    "tcp_step_max_mm": (float, "largest TCP move between two ticks so far, resets excluded [mm]"),
    "target_step_max_mm": (float, "largest move of the engaged target between two ticks so far [mm]"),
    "hand_age_s": (float, "seconds since the newest hand sample"),
    "episodes": (int, "episodes in the store, discarded ones included"),
    "kept": (int, "kept episodes in the store"),
    "discarded": (int, "discarded episodes in the store"),
    "successes": (int, "episodes in the store the task judged a success"),
    "labels": (str, "the store's labels in store order, joined by commas"),
    "last_label": (str, "label of the newest episode in the store"),
    "last_success": (str, "success of the newest episode: yes, no or unknown"),
    "last_status": (str, "status of the newest episode: kept or discarded"),
    "last_pairs": (int, "pairs of the newest episode"),
    "last_lost_pairs": (int, "pairs of the newest episode flagged as spanning a lost hand"),
    "last_seed": (int, "scene seed of the newest episode"),
    "jobs": (int, "jobs under the runs folder (the jobs screen's table)"),
    "jobs_running": (int, "jobs still running"),
    "jobs_done": (int, "jobs that finished with success"),
    "jobs_failed": (int, "jobs that failed, died or were cancelled"),
    "last_job": (str, "state of the newest job: running, done, cancelled, failed, died"),
    "last_job_kind": (str, "kind of the newest job: train, augment or eval"),
    "last_job_outcome": (str, "the newest job's one-line outcome (an evaluation's success rate, …)"),
    "screen": (str, "name of the screen on top (teleop, save_dialog, choice_dialog, …)"),
    "notifications": (str, "every notification shown so far, joined by ' | '"),
    "app_running": (bool, "the app has not exited"),
    "hand_done": (bool, "the operator has played out its episode and holds still (path = \"operator\" or \"task\")"),
    "operator_waiting": (bool, "the synthetic operator (path = \"task\") has its scene and waits for a recording"),
    "results_rows": (str, "the results screen's table as shown: cells joined by two spaces, rows by ' | '"),
    "held_out_success": (float, "held-out success of the newest training run under the runs folder, as the "
                                "results screen shows it (-1 when it shows none)"),
} | {f"drops.{reason}": (int, f"datagrams dropped as {reason}") for reason in DROP_REASONS}
"""Every name a predicate can use: its type and what it means (docs/scenarios.md lists them)."""

_TOKEN = re.compile(r"""\s*(?:
    (==|!=|<=|>=|<|>)                  # an operator
    | ("(?:[^"\\]|\\.)*"|'[^']*')        # a quoted string
    | (-?\d+(?:\.\d+)?)(?![\w.])          # a number
    | ([A-Za-z_][\w.]*)                  # a name or keyword
)""", re.VERBOSE)


@dataclass(frozen=True, slots=True)
class Clause:
    name: str
    op: str | None
    value: Any
    negate: bool
    other: str | None = None
    """The name whose value is compared, when VALUE is a name."""

    def holds(self, facts: dict[str, Any]) -> bool:
        have = facts.get(self.name)
        if self.other is not None:
            other = facts.get(self.other)
            if other is None:
                return self.negate
            return Clause(self.name, self.op, other, self.negate).holds(facts)
        if self.op is None:
            result = bool(have)
        elif have is None:
            result = False
        elif self.op == "contains":
            result = str(self.value) in str(have)
        else:
            result = {"==": have == self.value, "!=": have != self.value, "<": have < self.value,
                      "<=": have <= self.value, ">": have > self.value, ">=": have >= self.value}[self.op]
        return result != self.negate


@dataclass(frozen=True, slots=True)
class Predicate:
    """A parsed predicate; ``holds(facts)`` evaluates it against the runner's current facts."""

    source: str
    clauses: tuple[Clause, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for c in self.clauses for n in (c.name, c.other) if n is not None)

    def holds(self, facts: dict[str, Any]) -> bool:
        return all(c.holds(facts) for c in self.clauses)


def _tokens(source: str) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    pos = 0
    while pos < len(source):
        if source[pos:].strip() == "":
            break
        m = _TOKEN.match(source, pos)
        if m is None or m.end() == pos:
            raise ValueError(f"cannot read {source[pos:].strip()!r} in predicate {source!r}")
        op, string, number, word = m.groups()
        if op:
            out.append(("op", op))
        elif string:
            out.append(("value", bytes(string[1:-1], "utf-8").decode("unicode_escape")))
        elif number:
            out.append(("value", float(number) if "." in number else int(number)))
        elif word in ("true", "false"):
            out.append(("value", word == "true"))
        elif word in ("and", "not", "contains"):
            out.append(("op", word) if word == "contains" else (word, word))
        else:
            out.append(("name", word))
        pos = m.end()
    return out


def parse_predicate(source: str) -> Predicate:
    """Parse and type-check ``source``; ValueError with what was expected."""
    tokens = _tokens(source)
    if not tokens:
        raise ValueError("empty predicate; expected e.g. 'pairs >= 10' or 'engaged and tracked'")
    clauses: list[Clause] = []
    i = 0
    while True:
        negate = False
        if i < len(tokens) and tokens[i][0] == "not":
            negate, i = True, i + 1
        if i >= len(tokens) or tokens[i][0] != "name":
            got = tokens[i][1] if i < len(tokens) else "the end"
            raise ValueError(f"expected a name in predicate {source!r}, got {got!r}")
        name = tokens[i][1]
        if name not in NAMES:
            close = difflib.get_close_matches(name, NAMES, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f"; known names: {', '.join(sorted(NAMES))}"
            raise ValueError(f"unknown predicate name {name!r}{hint}")
        kind = NAMES[name][0]
        i += 1
        op = value = other = None
        if i < len(tokens) and tokens[i][0] == "op":
            op = tokens[i][1]
            if i + 1 >= len(tokens) or tokens[i + 1][0] not in ("value", "name"):
                raise ValueError(f"expected a value after {name} {op} in predicate {source!r}")
            if tokens[i + 1][0] == "name":
                other = tokens[i + 1][1]
                if NAMES.get(other, (None,))[0] is not kind or (kind is bool and op not in ("==", "!=")):
                    raise ValueError(f"{name} {op} {other}: compare a name only with a known name of its type")
            else:
                value = tokens[i + 1][1]
                _check(name, kind, op, value)
            i += 2
        elif kind is not bool:
            what = "text" if kind is str else "a number"
            raise ValueError(f"{name} is {what}: compare it (e.g. '{name} {_example(kind)}')")
        clauses.append(Clause(name, op, value, negate, other))
        if i == len(tokens):
            break
        if tokens[i][0] != "and":
            raise ValueError(f"expected 'and' or the end in predicate {source!r}, got {tokens[i][1]!r}")
        i += 1
    return Predicate(source, tuple(clauses))


def _check(name: str, kind: type, op: str, value: Any) -> None:
    if kind is str:
        if not isinstance(value, str) or op not in ("==", "!=", "contains"):
            raise ValueError(f"{name} is text: compare it with ==, != or contains and a quoted string")
    elif kind is bool:
        if not isinstance(value, bool) or op not in ("==", "!="):
            raise ValueError(f"{name} is true or false: write '{name}', 'not {name}' or '{name} == true'")
    elif isinstance(value, bool) or not isinstance(value, int | float) or op == "contains":
        raise ValueError(f"{name} is a number: compare it with ==, !=, <, <=, > or >= and a number")


def _example(kind: type) -> str:
    return '== "text"' if kind is str else ">= 1"

