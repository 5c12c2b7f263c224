"""Scripted demo collection through the real pipeline: hand → UDP → engine → recorder → store.

One ``HandSender`` streams an ``OperatorStream`` over loopback for the whole session; the engine
runs its fixed-rate loop and records each episode exactly as it records a person: reset the task
from the seed, engage at the rest pose, record while the operator plays the episode, label it
with the task's success, save, return the hand to rest.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

from vrimit_tui.errors import VrimitError
from vrimit_tui.operators.plan import TcpPlan
from vrimit_tui.operators.scripted import OperatorConfig, OperatorStream, ScriptedOperator
from vrimit_tui.tasks.base import Task, sim_config_for

if TYPE_CHECKING:
    from vrimit_tui.engine.engine import Engine, EngineConfig
    from vrimit_tui.robot.sim import Sim
    from vrimit_tui.store.store import DemoStore

ENGAGE_TIMEOUT_S = 3.0
"""How long to wait for the first hand samples to engage the clutch [s]."""
EPISODE_SLACK_S = 3.0
"""Extra wall time an episode may take beyond its path before it is abandoned [s]."""


class CollectError(VrimitError):
    """The scripted collection could not run (no hand samples reached the engine, a stalled episode)."""

    title = "Collection error"


@dataclass(slots=True)
class DemoResult:
    """One collected demo."""

    seed: int
    episode_id: str
    success: bool
    pairs: int
    """State-action pairs recorded (the paper's demo length)."""
    duration_s: float
    """Recorded wall time [s]."""
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def engine_config_for(task: Task, base: EngineConfig | None = None, operator: OperatorConfig | None = None,
                      rate_hz: float | None = None, port: int = 0) -> EngineConfig:
    """An engine config for collecting ``task``: its sim overrides, the operator's hand and scale, loopback."""
    from vrimit_tui.engine.engine import EngineConfig

    base = base or EngineConfig()
    op = operator or OperatorConfig()
    rate = rate_hz if rate_hz is not None else base.rate_hz
    return replace(
        base, rate_hz=rate, hand=op.hand, auto_engage=True,
        receiver=replace(base.receiver, host="127.0.0.1", port=port),
        retarget=replace(base.retarget, scale=op.scale, operator_yaw_deg=op.operator_yaw_deg),
        ik=replace(base.ik, dt_s=1.0 / rate),
        sim=sim_config_for(task, replace(base.sim, rate_hz=rate)),
    )


class _Episode:
    """One episode's hand path on the stream, and the operator's one look at the held cube."""

    def __init__(self, scripted: ScriptedOperator, stream: OperatorStream, plan: TcpPlan, sim: Sim) -> None:
        self._scripted, self._stream, self._plan, self._sim = scripted, stream, plan, sim
        self.path = scripted.hand_path(plan)
        self._look_at = scripted.look_time_s(plan)

    def played(self) -> bool:
        """Called every tick: looks when the plan says, True once the path has been played out."""
        if self._look_at is not None and self._stream.elapsed_s >= self._look_at:
            self._look_at = None
            self._stream.swap(self._scripted.hand_path(self._scripted.look(self._plan, self._sim)))
        return self._stream.finished


def _run_until(engine: Engine, done: Callable[[], bool], timeout_s: float) -> bool:
    engine.run(duration_s=timeout_s, between_ticks=done)
    return done()


def collect(
    engine: Engine, store: DemoStore, seeds: Iterable[int], operator: OperatorConfig | None = None,
    sender_seed: int = 0, progress: Callable[[DemoResult], None] | None = None,
) -> list[DemoResult]:
    """Record one scripted demo per seed with ``engine`` (which must have a task) into ``store``."""
    from vrimit_tui.hand.sender import HandSender, SenderConfig

    task = engine.task
    if task is None:
        raise CollectError("the engine has no task: build it with Engine(config, task=make_task(name))")
    op_config = operator or OperatorConfig()
    scripted = ScriptedOperator(task, op_config)
    stream = OperatorStream(op_config.rest_pos_m, op_config.hand)
    sender = HandSender(
        SenderConfig(target=engine.receiver.address, fmt=op_config.fmt, rate_hz=op_config.rate_hz,
                     hand=op_config.hand, noise=op_config.noise, seed=sender_seed),
        path=stream,
    )
    results: list[DemoResult] = []
    with sender:
        for seed in seeds:
            engine.reset_episode(seed)
            if not _run_until(engine, lambda: engine.engaged, ENGAGE_TIMEOUT_S):
                raise CollectError(
                    f"no hand samples engaged the engine within {ENGAGE_TIMEOUT_S:g} s "
                    f"(sender → {engine.receiver.address}, dropped {dict(engine.receiver.stats.dropped)})"
                )
            episode = _Episode(scripted, stream, scripted.tcp_plan(seed), engine.sim)
            engine.start_recording(operator=scripted.name, source="synthetic", seed=seed)
            stream.play(episode.path)
            limit_s = episode.path.duration_s + EPISODE_SLACK_S
            if not _run_until(engine, episode.played, limit_s):
                engine.discard_recording()
                raise CollectError(f"episode {seed} did not finish within {limit_s:.1f} s")
            engine.stop_recording()
            success = bool(task.success(engine.sim))
            result = DemoResult(
                seed=seed, episode_id="", success=success, pairs=engine.recorder.pair_count,
                duration_s=round(engine.recorder.duration_s, 3), info=task.info(engine.sim),
            )
            result.episode_id = engine.save_recording(store, success=success)
            results.append(result)
            if progress is not None:
                progress(result)
            stream.return_to_rest()
            _run_until(engine, lambda: stream.finished, ENGAGE_TIMEOUT_S)
    return results
