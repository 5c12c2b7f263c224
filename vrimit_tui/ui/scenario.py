"""Runs a scenario through the real app: Textual's Pilot presses the keys, the real engine process runs,
a real ``vrimit send`` streams the hand over loopback, faults are real datagrams and real pauses.

Each step passes or fails on its own line; a wait that times out reports the last telemetry it
saw. The scenario's facts (what predicates read) come from the app's newest telemetry snapshot,
the store on disk and the screen on top.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from textual.widgets import DataTable

from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.operators.synthetic import WAITING_FOR_RECORDING
from vrimit_tui.scenario.faults import start_fault
from vrimit_tui.scenario.operator_hand import OperatorHand
from vrimit_tui.scenario.report import ScenarioResult, StepResult
from vrimit_tui.scenario.spec import FaultSpec, Scenario, Step
from vrimit_tui.session.config import TASK_OPERATOR, SessionConfig, SyntheticConfig
from vrimit_tui.ui.app import VrimitApp, make_app
from vrimit_tui.ui.config import AppConfig
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.screens.teleop import TeleopScreen
from vrimit_tui.waiting import WaitTimeout, wait_until

START_TIMEOUT_S = 120.0
"""The engine loads PyBullet and placo in a fresh process first."""
POLL_S = 0.05

_SCREEN_NAMES = {"TeleopScreen": "teleop", "SaveDialog": "save_dialog", "ChoiceDialog": "choice_dialog",
                 "TaskDialog": "task_dialog", "HelpDialog": "help_dialog"}


def app_for(scenario: Scenario, store: Path) -> VrimitApp:
    """The app a scenario describes, on a free loopback port; its own synthetic hand unless the scripted
    operator (which the runner streams from outside) drives it."""
    a, h = scenario.app, scenario.hand
    synthetic = None
    if h.path != "operator":
        extra = ["--dropout-prob", f"{h.dropout_prob:g}", "--dropout-ms", f"{h.dropout_ms:g}"] if h.dropout_prob else []
        synthetic = SyntheticConfig(path=h.path, fmt=h.format, rate_hz=h.rate_hz, noise_mm=h.noise_mm,
                                    extra_args=tuple(extra))
    engine = replace(EngineConfig(), rate_hz=a.rate_hz, auto_engage=not a.manual_clutch,
                     receiver=ReceiverConfig(port=0, transport=h.transport))
    session = SessionConfig(engine=engine, task=a.task, store=store, operator=a.operator, synthetic=synthetic,
                            first_seed=a.first_seed, source="synthetic")
    return make_app(AppConfig(session=session, refresh_hz=a.refresh_hz))


class _Facts:
    """What predicates read, computed on demand from the app, its telemetry, the store and the operator."""

    def __init__(self, app: VrimitApp, store: Path) -> None:
        self.app, self.store = app, store
        self.operator: OperatorHand | None = None
        self.faults: list[Any] = []
        """The faults started so far (a garbage fault counts what it sent)."""

    def gather(self, names: tuple[str, ...]) -> dict[str, Any]:
        t = self.app.telemetry
        facts: dict[str, Any] = {"app_running": self.app.is_running, "screen": self._screen(),
                                 "notifications": " | ".join(n.message for n in self.app.notices),
                                 "hand_done": bool(getattr(self.operator or self.app.session.source, "finished",
                                                           False)),
                                 "garbage_sent": sum(getattr(f, "sent", 0) for f in self.faults)}
        source = self.operator or self.app.session.source
        facts["operator_waiting"] = getattr(source, "phase", "") == WAITING_FOR_RECORDING
        if t is not None:
            facts |= _telemetry_facts(t)
        if "results_rows" in names or "held_out_success" in names:
            facts |= _results_facts(self.app)
        facts |= self._guide_facts()
        if any(n in _STORE_NAMES or (n.startswith("last_") and not n.startswith("last_job")) for n in names):
            facts |= _store_facts(self.store, with_lost="last_lost_pairs" in names)
        if any(n.startswith(("jobs", "last_job")) for n in names):
            facts |= _job_facts()
        return facts

    def _guide_facts(self) -> dict[str, Any]:
        for screen in self.app.screen_stack:
            if isinstance(screen, TeleopScreen) and (panel := screen.guidance_panel) is not None:
                g = panel.guidance
                return {"guide_phase": g.phase if g is not None else "", "guide_phases": ", ".join(panel.phases_seen)}
        return {}

    def _screen(self) -> str:
        name = type(self.app.screen).__name__
        return _SCREEN_NAMES.get(name, getattr(self.app.screen, "SCREEN_NAME", name))


_STORE_NAMES = {"episodes", "kept", "discarded", "successes", "labels"}


def _telemetry_facts(t: Telemetry) -> dict[str, Any]:
    lat_ms = t.latency_us / 1000.0
    facts: dict[str, Any] = {
        "engaged": t.engaged, "tracked": t.tracked, "fingers_tracked": t.fingers_tracked, "recording": t.recording,
        "has_episode": t.has_episode, "pairs": t.pair_count, "received": t.received, "accepted": t.accepted,
        "dropped": sum(t.drops.values()), "unaccounted": t.received - t.accepted - sum(t.drops.values()),
        "wire": t.wire, "success_now": bool(t.success_now),
        "gripper_open": t.gripper_open, "gripper_cmd": t.gripper_cmd, "episode_seed": t.episode_seed,
        "on_time": t.on_time_fraction, "overruns": t.overruns,
        "latency_p50_ms": float(np.percentile(lat_ms, 50)) if lat_ms.size else None,
        "latency_p99_ms": float(np.percentile(lat_ms, 99)) if lat_ms.size else None,
        "tcp_step_max_mm": 1000.0 * t.tcp_step_max_m, "target_step_max_mm": 1000.0 * t.target_step_max_m,
        "hand_age_s": t.hand_age_s,
    } | {f"drops.{reason}": n for reason, n in t.drops.items()}
    if np.all(np.isfinite(t.goal_pos_m)):
        facts["tcp_to_goal_cm"] = 100.0 * float(np.linalg.norm(t.tcp_pos_m - t.goal_pos_m))
        if np.all(np.isfinite(t.object_pos_m)):
            facts["object_to_goal_cm"] = 100.0 * float(np.linalg.norm(t.object_pos_m - t.goal_pos_m))
    return facts


def _store_facts(path: Path, with_lost: bool) -> dict[str, Any]:
    from vrimit_tui.errors import StoreError
    from vrimit_tui.store.store import DemoStore

    facts: dict[str, Any] = {"episodes": 0, "kept": 0, "discarded": 0, "successes": 0, "labels": ""}
    if not path.exists():
        return facts
    try:
        with DemoStore.open(path) as store:
            infos = store.episodes()
            last = store.get_episode(infos[-1].id, with_traj=False, with_raw=False) if infos and with_lost else None
    except StoreError:
        return facts
    facts |= {"episodes": len(infos), "kept": sum(i.status == "kept" for i in infos),
              "discarded": sum(i.status == "discarded" for i in infos),
              "successes": sum(i.success is True for i in infos), "labels": ",".join(i.label for i in infos)}
    if infos:
        i = infos[-1]
        facts |= {"last_label": i.label, "last_status": i.status, "last_pairs": i.n_pairs, "last_seed": i.seed,
                  "last_success": {True: "yes", False: "no", None: "unknown"}[i.success]}
    if last is not None:
        facts["last_lost_pairs"] = int(np.count_nonzero(last.lost))
    return facts


def _results_facts(app: VrimitApp) -> dict[str, Any]:
    """The results screen's table as it is drawn, and the held-out cell of the newest run of this runs folder."""
    from vrimit_tui.paths import runs_root
    from vrimit_tui.ui.screens.results import HELD_OUT_COLUMN, ResultsScreen

    screen = next((s for s in app.screen_stack if isinstance(s, ResultsScreen)), None)
    if screen is None:
        return {"results_rows": "", "held_out_success": -1.0}
    table = screen.query_one(DataTable)
    rows = [[str(c) for c in table.get_row_at(i)] for i in range(table.row_count)]
    held = -1.0
    root = runs_root().resolve()
    ours = [(r.result.path.name, i) for i, r in enumerate(screen.rows)
            if r.result is not None and r.result.kind == "train" and r.result.path.resolve().is_relative_to(root)]
    if ours and len(screen.cells) == len(screen.rows):  # every column's cell, shown or left out at this width
        cell = screen.cells[max(ours)[1]][HELD_OUT_COLUMN][0].plain.split()
        with contextlib.suppress(ValueError, IndexError):
            held = float(cell[0])
    return {"results_rows": " | ".join("  ".join(r) for r in rows), "held_out_success": held}


def _job_facts() -> dict[str, Any]:
    """The jobs the app started, read from their folders as the jobs screen reads them."""
    from vrimit_tui.jobs.board import JobBoard
    from vrimit_tui.paths import runs_root

    statuses = sorted(JobBoard(runs_root()).refresh(), key=lambda s: s.record.created_unix_s)
    facts: dict[str, Any] = {"jobs": len(statuses), "jobs_running": sum(s.active for s in statuses),
                             "jobs_done": sum(s.state == "done" for s in statuses),
                             "jobs_failed": sum(s.state in ("failed", "died", "cancelled") for s in statuses)}
    if statuses:
        last = statuses[-1]
        facts |= {"last_job": last.state, "last_job_kind": last.record.kind, "last_job_outcome": last.outcome}
    return facts


def _telemetry_line(t: Telemetry | None) -> str:
    if t is None:
        return "no telemetry yet"
    drops = {k: v for k, v in t.drops.items() if v}
    return (f"engaged={t.engaged} tracked={t.tracked} recording={t.recording} pairs={t.pair_count} "
            f"received={t.received} accepted={t.accepted} drops={drops} seed={t.episode_seed} "
            f"tcp={np.round(t.tcp_pos_m, 3).tolist()} on_time={t.on_time_fraction:.3f}")


async def run_scenario(scenario: Scenario, screenshots: Path | None = None, echo: Any = None) -> ScenarioResult:
    """Run ``scenario`` headless and return its result (never raises for a failing step)."""
    result = ScenarioResult(scenario.name, str(scenario.path))
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="vrimit-scenario-") as tmp, _runs_root(Path(tmp) / "runs"):
        store = Path(tmp) / "demos.zarr"
        if scenario.app.store != "fresh":
            shutil.copytree(scenario.path.parent / scenario.app.store, store)
        app = app_for(scenario, store)
        try:
            await asyncio.wait_for(_drive(app, scenario, store, result, screenshots, echo), scenario.timeout_s)
        except TimeoutError:
            result.error = f"the scenario ran past its timeout_s = {scenario.timeout_s:g} s"
    result.passed = not result.error and all(s.passed for s in result.steps) and len(result.steps) == len(
        scenario.steps)
    result.seconds = round(time.monotonic() - t0, 2)
    return result


@contextlib.contextmanager
def _runs_root(path: Path) -> Iterator[None]:
    """Jobs and their run folders go to the scenario's temporary folder, never into the checkout."""
    from vrimit_tui.paths import RUNS_ENV

    before = os.environ.get(RUNS_ENV)
    os.environ[RUNS_ENV] = str(path)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(RUNS_ENV, None)
        else:
            os.environ[RUNS_ENV] = before


async def _drive(app: VrimitApp, scenario: Scenario, store: Path, result: ScenarioResult,
                 screenshots: Path | None, echo: Any) -> None:
    run = _Run(app, scenario, _Facts(app, store), screenshots)
    async with app.run_test(size=scenario.app.size) as pilot:
        started = await _until(pilot, lambda: app.telemetry is not None or not app.is_running, START_TIMEOUT_S)
        if not started or app.telemetry is None:
            error = app.start_error.message if app.start_error else "the app did not start"
            result.error = f"the app did not start within {START_TIMEOUT_S:g} s: {error}"
            return
        h = scenario.hand
        if h.path == "operator":
            run.facts.operator = OperatorHand(scenario.app.task, app.session.listen, fmt=h.format, rate_hz=h.rate_hz,
                                              noise_mm=h.noise_mm, transport=h.transport)
            run.facts.operator.start()
        timed = [asyncio.create_task(_timed_fault(run, f)) for f in scenario.hand.faults]
        try:
            for step in scenario.steps:
                outcome = await _run_step(run, pilot, step)
                result.steps.append(outcome)
                if echo is not None:
                    echo(outcome.line())
                if not outcome.passed:
                    break
        finally:
            for task in timed:
                task.cancel()
            for fault in run.pending:
                fault.finish()
            if run.facts.operator is not None:
                run.facts.operator.stop()


class _Run:
    """One scenario being run: the app, what predicates read, and the faults in progress."""

    def __init__(self, app: VrimitApp, scenario: Scenario, facts: _Facts, screenshots: Path | None) -> None:
        self.app, self.scenario, self.facts, self.screenshots = app, scenario, facts, screenshots
        self.pending: list[Any] = facts.faults

    def start_fault(self, fault: FaultSpec) -> None:
        session = self.app.session
        source = self.facts.operator if self.facts.operator is not None else session.source
        syn = session.config.synthetic
        if syn is None or syn.path == TASK_OPERATOR:  # a second sender's stream: a plain path
            syn = SyntheticConfig(path="circle", fmt=self.scenario.hand.format)
        args = syn.sender_args(session.config.engine.hand)
        self.pending.append(start_fault(fault.kind, fault.seconds, fault.rate_hz, session.listen, source, args))


async def _pause(pilot: Any, seconds: float) -> None:
    """Let the app run for ``seconds``; once it has exited (a quit step), just wait."""
    if pilot.app.is_running:
        await pilot.pause(seconds)
    else:
        await asyncio.sleep(seconds)


async def _until(pilot: Any, predicate: Any, timeout_s: float) -> bool:
    """Whether ``predicate()`` came to hold within ``timeout_s`` (a step's outcome, not an error)."""
    try:
        await wait_until(predicate, timeout_s, "a scenario step", pause=lambda s: _pause(pilot, s), poll_s=POLL_S)
    except WaitTimeout:
        return False
    return True


async def _timed_fault(run: _Run, fault: FaultSpec) -> None:
    await asyncio.sleep(fault.at_s)
    run.start_fault(fault)


async def _run_step(run: _Run, pilot: Any, step: Step) -> StepResult:
    app, facts = run.app, run.facts
    t0 = time.monotonic()

    def done(passed: bool, detail: str = "") -> StepResult:
        return StepResult(step.index, step.describe(), passed, round(time.monotonic() - t0, 2), detail)

    if step.kind == "press":
        if not app.is_running:
            return done(False, "the app has exited")
        await press_keys(pilot, *step.keys)
        await _pause(pilot, 0.1)
        return done(True)
    if step.kind == "type":
        await press_keys(pilot, *step.text)
        return done(True)
    if step.kind == "sleep":
        await _pause(pilot, step.seconds)
        return done(True)
    if step.kind == "screen":
        await _until(pilot, lambda: any(isinstance(s, TeleopScreen) for s in app.screen_stack), step.timeout_s)
        app.show_screen(step.name)
        ok = await _until(pilot, lambda: facts._screen() == step.name, step.timeout_s)
        return done(ok, "" if ok else f"the screen on top is {facts._screen()}")
    if step.kind == "screenshot":
        if run.screenshots is None:
            return done(True, "(no --screenshots folder)")
        run.screenshots.mkdir(parents=True, exist_ok=True)
        app.save_screenshot(filename=f"{run.scenario.path.stem}-{step.name}", path=str(run.screenshots))
        return done(True)
    if step.kind == "fault":
        assert step.fault is not None
        run.start_fault(step.fault)
        return done(True)
    if step.kind == "hand":
        operator = facts.operator
        assert operator is not None  # the spec allows hand steps only with the scripted operator
        if step.name == "play":
            t = app.telemetry
            operator.play(t.episode_seed if t and t.episode_seed is not None else 0, lambda: app.telemetry)
        else:
            operator.return_to_rest()
        return done(True)
    predicate = step.predicate
    assert predicate is not None
    names = predicate.names
    if step.kind == "assert":
        await _pause(pilot, 0.1)
        seen = facts.gather(names)
        ok = predicate.holds(seen)
        return done(ok, "" if ok else f"saw {_shown(seen, names)}; {_telemetry_line(app.telemetry)}")
    last: dict[str, Any] = {}

    def holds() -> bool:
        last.update(facts.gather(names))
        return predicate.holds(last)

    if await _until(pilot, holds, step.timeout_s):
        return done(True)
    return done(False, f"timed out; last saw {_shown(last, names)}; {_telemetry_line(app.telemetry)}")


def _shown(facts: dict[str, Any], names: tuple[str, ...]) -> str:
    return ", ".join(f"{n}={facts.get(n)!r}" for n in names)
