"""What a scenario run produced: a pass/fail line per step, a summary, JSON and JUnit XML."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


@dataclass(slots=True)
class StepResult:
    index: int
    text: str
    passed: bool
    seconds: float
    detail: str = ""
    """Why it failed (with the last telemetry it saw), or what it measured."""

    def line(self) -> str:
        mark = "PASS" if self.passed else "FAIL"
        detail = f"\n        {self.detail}" if self.detail and not self.passed else ""
        return f"  {mark}  steps[{self.index}] {self.text} ({self.seconds:.1f} s){detail}"


@dataclass(slots=True)
class ScenarioResult:
    name: str
    file: str
    passed: bool = False
    seconds: float = 0.0
    steps: list[StepResult] = field(default_factory=list)
    error: str = ""
    """A failure outside any step (the app did not start, the scenario ran past its timeout)."""

    def lines(self) -> list[str]:
        head = f"{'PASS' if self.passed else 'FAIL'}  {self.name}  ({self.file}, {self.seconds:.1f} s)"
        out = [head, *(s.line() for s in self.steps)]
        if self.error:
            out.append(f"  FAIL  {self.error}")
        return out

    def failure(self) -> str:
        """One paragraph saying what failed, for a test report."""
        bad = [s for s in self.steps if not s.passed]
        if bad:
            return f"steps[{bad[0].index}] {bad[0].text}: {bad[0].detail}"
        return self.error or "failed"

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def summary(results: list[ScenarioResult]) -> dict[str, Any]:
    """The ``--json`` object: counts and every scenario with its steps."""
    return {"scenarios": len(results), "passed": sum(r.passed for r in results),
            "failed": sum(not r.passed for r in results), "seconds": round(sum(r.seconds for r in results), 2),
            "results": [r.to_json() for r in results]}


def write_junit(results: list[ScenarioResult], path: Path) -> None:
    """JUnit XML: one test case per scenario, its step lines as system-out, the first failure as failure."""
    root = ET.Element("testsuites")
    suite = ET.SubElement(root, "testsuite", name="vrimit scenarios", tests=str(len(results)),
                       failures=str(sum(not r.passed for r in results)), time=f"{sum(r.seconds for r in results):.3f}")
    for r in results:
        case = ET.SubElement(suite, "testcase", classname="scenarios", name=r.name, file=r.file,
                             time=f"{r.seconds:.3f}")
        if not r.passed:
            ET.SubElement(case, "failure", message=r.failure()).text = "\n".join(r.lines())
        ET.SubElement(case, "system-out").text = "\n".join(r.lines())
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
