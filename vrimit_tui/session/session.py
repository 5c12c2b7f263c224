"""An operator's teleop session: the engine process, the hand source, the task's episodes and the store.

The operator app is a thin view over this object, and scenarios and benches drive the same one:
it turns an operator's intent (engage, record, save with a label, discard, next scene, home,
switch task) into engine commands, picks each episode's scene seed, and checks that the store
takes the task's demos before anything is recorded. It never ticks or steps anything itself.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

from vrimit_tui.engine import protocol as p
from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.engine.writer import SaveOutcome
from vrimit_tui.errors import ConfigError, PortInUseError, RobotError, StoreError
from vrimit_tui.hand.protocol import TCP_DEFAULT_FORMAT, codec_named
from vrimit_tui.learning.data import DemoCounts
from vrimit_tui.session.config import TASK_OPERATOR, SessionConfig, SyntheticConfig
from vrimit_tui.store.fit import check_store_fits
from vrimit_tui.store.seeds import SeedClaims
from vrimit_tui.tasks.registry import make_task


class EngineLike(Protocol):
    """What the session needs of an engine: ``EngineProcess``, or a replay of recorded telemetry."""

    address: tuple[str, int] | None

    def snapshot(self) -> Telemetry: ...

    def request(self, cmd: p.Command, timeout_s: float = 5.0) -> Any: ...

    def save_outcomes(self) -> list[SaveOutcome]: ...

    @property
    def alive(self) -> bool: ...

    def stop(self, timeout_s: float = 5.0) -> None: ...


@dataclass(frozen=True, slots=True)
class StoreSummary:
    """What the recording panel says about the store (read without its lock)."""

    path: Path
    exists: bool
    kept: int = 0
    discarded: int = 0
    last_id: str | None = None
    error: str | None = None
    """Why the store could not be read (it is damaged, not a store, …)."""
    counts: DemoCounts | None = None
    """What training on the session's task would take of the kept demos (None: no store yet)."""


class ReplayEngine:
    """A fixed telemetry snapshot standing in for the engine (UI snapshot tests, offline views).

    It answers reads; every command is refused, since nothing can be driven.
    """

    def __init__(self, telemetry: Telemetry, address: tuple[str, int] = ("127.0.0.1", 9000)) -> None:
        self._telemetry = telemetry
        self.address: tuple[str, int] | None = address

    def snapshot(self) -> Telemetry:
        return self._telemetry

    def request(self, cmd: p.Command, timeout_s: float = 5.0) -> Any:
        raise RobotError(f"this is a recorded snapshot: {type(cmd).__name__} cannot drive it")

    def save_outcomes(self) -> list[SaveOutcome]:
        return []

    @property
    def alive(self) -> bool:
        return True

    def stop(self, timeout_s: float = 5.0) -> None:
        return None


class TeleopSession:
    """One operator's session (see the module docstring). Not thread-safe: call it from one thread
    at a time (the app runs slow commands in a worker, one after another)."""

    def __init__(self, config: SessionConfig, engine: EngineLike | None = None) -> None:
        self.config = config
        self.task = config.task
        self._engine = engine
        self._owns_engine = engine is None
        self._switching = False
        self._source: Any = None
        self._video: Any = None
        self.video_notice: str | None = None
        """Why the headset video is off although configured (its port taken …), one line; None otherwise."""
        self.seed: int | None = None
        """Scene seed of the current episode."""
        self.saved_ids: list[str] = []
        """Episodes this session saved (the store reported them durable), oldest first."""
        self.saves_pending: set[int] = set()
        """Tickets of the saves handed to the engine whose outcome has not been collected yet."""
        self._unreported: list[SaveOutcome] = []
        """Outcomes a task switch waited for, kept for the next ``collect_saves``."""
        self._claims: SeedClaims | None = None

    # -- lifecycle -----------------------------------------------------------------------------
    @property
    def engine(self) -> EngineLike:
        if self._engine is None:
            raise RobotError("the engine is not running")
        return self._engine

    @property
    def engine_died(self) -> bool:
        """The engine this session runs has stopped on its own: not the one a task switch stops and
        replaces (the app polls from its own thread while the switch runs on the session's)."""
        engine = self._engine
        if engine is None or engine.alive:
            return False
        return not self._switching and engine is self._engine

    @property
    def store_path(self) -> Path:
        """Where this session saves the current task's demos."""
        return self.config.store_for(self.task)

    @property
    def transport(self) -> str:
        """``udp`` or ``tcp``: how the hand samples arrive."""
        return self.config.engine.receiver.transport

    @property
    def listen(self) -> tuple[str, int]:
        """The engine's bound address (the port the OS picked when the config says 0)."""
        if self._engine is not None and self._engine.address is not None:
            return self._engine.address
        c = self.config.engine.receiver
        return c.host, c.port

    @property
    def log_path(self) -> Path:
        """Where the engine process writes what it prints (beside the store, so the app's screen stays clean)."""
        return self.store_path.parent / "logs" / "engine.log"

    def check_store(self, task: str) -> None:
        """SchemaMismatchError (one line) unless the store for ``task`` takes its demos; StoreError if unreadable."""
        check_store_fits(self.config.store_for(task), task, make_task(task).state_names)

    def start_engine(self, timeout_s: float = 60.0) -> None:
        """Check the store, start the engine process (seconds: PyBullet and placo load) and set the first
        scene. Any thread; raises VrimitError with a message an operator can act on."""
        if self._engine is not None and not self._owns_engine:
            return
        from vrimit_tui.engine.process import EngineProcess

        self.check_store(self.task)
        engine = EngineProcess(self.config.engine, task=self.task, log_path=self.log_path)
        engine.start(timeout_s)
        self._engine = engine
        try:
            self._set_scene(self._first_seed())
        except BaseException:
            engine.stop()
            self._engine = None
            raise
        self._attach_video(engine.telemetry_name, engine.scheduling is not None and engine.scheduling.realtime)

    def _attach_video(self, telemetry_name: str | None, realtime: bool = False) -> None:
        """Start the headset video on first use, without waiting for it (a failure is a notice, never an
        error) and point it at the engine's telemetry; a task switch points it at the new engine."""
        config = self.config.headset_video
        if config is None or self.video_notice is not None:
            return
        if self._video is None:
            from vrimit_tui.headset.process import HeadsetVideo

            video = HeadsetVideo(config)
            try:
                video.start()
            except ConfigError as exc:
                self.video_notice = exc.message
                return
            self._video = video
        self._video.attach(telemetry_name, self.task, realtime)

    def video_stats(self) -> dict[str, Any] | None:
        """The headset video's client, state, fps and frame age (``notice`` when it is off); None unconfigured."""
        config = self.config.headset_video
        if config is None:
            return None
        video = self._video
        if video is None:
            return {"notice": (self.video_notice or "starting").removeprefix("headset video: "), "port": config.port}
        stats = video.stats()
        if video.error is not None:
            return {"notice": video.error.removeprefix("headset video: "), "port": config.port}
        if video.port is None:
            return {"notice": "starting", "port": config.port}
        return {"port": video.port, "host": config.host, **stats}

    def toggle_headset_camera(self) -> str:
        """Switch the headset view between the operator's head and the overview camera; the new mode."""
        if self._video is None:
            raise ConfigError(self.video_notice or "the headset video is off (started without --no-headset-video?)")
        return self._video.toggle_camera()

    def start_source(self) -> None:
        """Start the synthetic hand, if configured, aimed at the engine. Call it from the thread that
        lives as long as the session (it ends with that thread)."""
        syn = self.config.synthetic
        if syn is None or self._source is not None:
            return
        from vrimit_tui.engine.source import SyntheticSource

        host, port = self.listen
        transport = self.config.engine.receiver.transport
        # Over TCP a format travels as newline-terminated lines, if the codec table says it can.
        fmt = syn.fmt if transport == "udp" or codec_named(syn.fmt).tcp_framed else TCP_DEFAULT_FORMAT
        if syn.path == TASK_OPERATOR:
            self._source = self._task_operator((host, port), fmt, syn)
            self._source.start()
            if self.seed is not None:
                self._source.scene_ready(self.seed)
            return
        args = replace(syn, fmt=fmt).sender_args(self.config.engine.hand)
        self._source = SyntheticSource((host, port), args, transport=transport, key=self.config.engine.receiver.key)
        self._source.start()

    def _task_operator(self, target: tuple[str, int], fmt: str, syn: SyntheticConfig) -> Any:
        from vrimit_tui.operators.synthetic import TaskOperator, telemetry_reader

        c = self.config.engine
        key = c.receiver.key
        return TaskOperator(self.task, target, telemetry_reader(self.snapshot), fmt="binary" if key else fmt,
                            rate_hz=syn.rate_hz, noise_mm=syn.noise_mm, transport=c.receiver.transport,
                            hand=c.hand, key=key, scale=c.retarget.scale,
                            operator_yaw_deg=c.retarget.operator_yaw_deg)

    def start(self, timeout_s: float = 60.0) -> None:
        """``start_engine`` then ``start_source``, from the calling thread."""
        self.start_engine(timeout_s)
        self.start_source()

    @property
    def source(self) -> Any:
        """The synthetic hand's ``SyntheticSource`` while it runs (None without one)."""
        return self._source

    def source_finished(self) -> str | None:
        """What to tell the operator once a fixed synthetic path has been streamed to its end (None while it
        streams, without one, and for the task operator, which holds still between episodes)."""
        syn = self.config.synthetic
        if syn is None or syn.path == TASK_OPERATOR or not getattr(self._source, "finished", False):
            return None
        return (f"the synthetic hand's {syn.path!r} path has finished: it sends nothing more, so the hand shows "
                "LOST (vrimit --synthetic streams a synthetic operator that does each scene's task)")

    def source_error(self) -> str | None:
        """The synthetic sender's error text if it failed (None while it runs or when there is none)."""
        return self._source.check() if self._source is not None else None

    def stop(self, saves_timeout_s: float = 30.0) -> list[SaveOutcome]:
        """Stop the hand source and the engine, after the saves in flight ended (up to ``saves_timeout_s``);
        returns their outcomes (``saved_ids`` has the saved ones). An episode still in memory is saved
        by the engine itself (labelled ``interrupted``): discard it first if it should go."""
        if self._source is not None:
            self._source.stop()
            self._source = None
        outcomes: list[SaveOutcome] = []
        if self._engine is not None and self.saves_pending:
            # An engine that died (RobotError) saved what it could; the rest is in its log.
            with contextlib.suppress(RobotError):
                outcomes = self.wait_saves(saves_timeout_s)
        if self._video is not None:
            self._video.stop()
            self._video = None
        if self._engine is not None and self._owns_engine:
            self._engine.stop()
            self._engine = None
        self._release_claims()
        return outcomes

    # -- reading -------------------------------------------------------------------------------
    def snapshot(self) -> Telemetry:
        return self.engine.snapshot()

    def store_summary(self) -> StoreSummary:
        """Episodes kept and discarded in the store (a reader's open: two small JSON files)."""
        from vrimit_tui.store.store import DemoStore

        path = self.store_path
        if not path.exists():
            return StoreSummary(path, exists=False)
        try:
            with DemoStore.open(path) as store:
                infos = store.episodes()
        except StoreError as exc:
            return StoreSummary(path, exists=True, error=exc.message)
        kept = sum(1 for i in infos if i.status == "kept")
        return StoreSummary(path, True, kept, len(infos) - kept, infos[-1].id if infos else None,
                            counts=DemoCounts.of(infos, self.task))

    # -- operator commands ---------------------------------------------------------------------
    def toggle_clutch(self) -> bool:
        """Engage when released, release when engaged; returns True when it asked to engage."""
        engage = not self.snapshot().engaged
        self.engine.request(p.Engage() if engage else p.Release())
        return engage

    def engage(self) -> None:
        self.engine.request(p.Engage())

    def release(self) -> None:
        self.engine.request(p.Release())

    def toggle_recording(self) -> bool:
        """Start recording (refused while an unsaved episode is in memory) or stop it; True if it started."""
        t = self.snapshot()
        if t.recording:
            self.engine.request(p.RecordStop())
            return False
        if t.has_episode:
            raise ConfigError("an unsaved episode is in memory: save it (s) or discard it (x) first")
        source = self.config.source or ("synthetic" if self.config.synthetic is not None else "operator")
        self.engine.request(p.RecordStart(operator=self.config.operator, source=source, store=str(self.store_path)))
        return True

    def stopped(self) -> Telemetry:
        """Stop the recording (if one runs) and return the first snapshot that shows it stopped: the pair
        count a save prompt states is the one the engine will save."""
        if self.snapshot().recording:
            self.engine.request(p.RecordStop())
            self._published(lambda t: not t.recording)
        return self.snapshot()

    def save(self, label: str = "", success: bool | None = None) -> int:
        """Hand the episode in memory (stopping it if recording) to the engine's writer with ``label``,
        then set the next scene; the loop never waits for the store. Returns the save's ticket: its
        outcome (the episode id, or the error) comes from ``collect_saves``. ``success`` None lets the
        task judge."""
        if not self.snapshot().has_episode:
            raise ConfigError("nothing recorded to save: start a recording first (r)")
        ticket = int(self.engine.request(p.Save(store=str(self.store_path), success=success, label=label)))
        self.saves_pending.add(ticket)
        self._set_scene(self._advance_seed())
        self._published(lambda t: not t.has_episode)
        return ticket

    def _published(self, done: Any, timeout_s: float = 1.0) -> None:
        """Wait (briefly) until the telemetry shows what the command just answered did, so the next
        command decided on a snapshot (``toggle_recording``) never reads the state before it."""
        deadline = time.monotonic() + timeout_s
        while not done(self.snapshot()) and time.monotonic() < deadline:
            time.sleep(0.005)

    def collect_saves(self) -> list[SaveOutcome]:
        """The saves that ended since the last call (each once); the saved ones join ``saved_ids``.
        A failed one is back in the engine's memory as soon as nothing else is: save it again or discard it."""
        fresh = self.engine.save_outcomes()
        for outcome in fresh:
            self.saves_pending.discard(outcome.ticket)
            if outcome.episode_id is not None:
                self.saved_ids.append(outcome.episode_id)
        kept, self._unreported = self._unreported, []
        return kept + fresh

    def wait_saves(self, timeout_s: float = 30.0) -> list[SaveOutcome]:
        """``collect_saves`` until no save of this session is in flight; RobotError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        outcomes = self.collect_saves()
        while self.saves_pending:
            if time.monotonic() > deadline:
                raise RobotError(f"{len(self.saves_pending)} save(s) did not end within {timeout_s:.0f} s")
            time.sleep(0.02)
            outcomes += self.collect_saves()
        return outcomes

    def save_and_wait(self, label: str = "", success: bool | None = None, timeout_s: float = 30.0) -> str:
        """``save``, then wait for its outcome: the episode id, or the store's error raised as itself."""
        ticket = self.save(label, success)
        for outcome in self.wait_saves(timeout_s):
            if outcome.ticket == ticket:
                if outcome.error is not None:
                    raise outcome.error
                return str(outcome.episode_id)
        raise RobotError(f"save {ticket} was not reported")

    def discard(self) -> None:
        """Throw the episode in memory away and set the same scene again, to retry it."""
        if not self.snapshot().has_episode:
            raise ConfigError("nothing recorded to discard")
        self.engine.request(p.Discard())
        self._set_scene(self.seed if self.seed is not None else self._advance_seed())
        self._published(lambda t: not t.has_episode)

    def new_episode(self) -> int:
        """Skip to the next scene (refused while an episode is in memory); returns its seed."""
        if self.snapshot().has_episode:
            raise ConfigError("an unsaved episode is in memory: save it (s) or discard it (x) first")
        seed = self._advance_seed()
        self._set_scene(seed)
        return seed

    def home(self) -> None:
        """Release the clutch and bring the arm smoothly back to its ready pose."""
        self.engine.request(p.Home())

    def switch_task(self, task: str, timeout_s: float = 60.0) -> None:
        """Restart the engine with ``task``'s scene on the same port; refused (before anything stops)
        while an episode is in memory or when the store would not take the task's demos."""
        make_task(task)
        if task == self.task:
            return
        if not self._owns_engine:
            raise ConfigError("this session shows a recorded engine; it cannot switch tasks")
        if self._engine is not None and self.snapshot().has_episode:
            raise ConfigError("an unsaved episode is in memory: save it (s) or discard it (x) before switching task")
        self.check_store(task)
        if self.saves_pending:  # the old engine's saves end (and are reported) before it stops
            self._unreported = self.wait_saves()
        host, port = self.listen
        had_source = self._source is not None
        if self._source is not None:
            self._source.stop()
            self._source = None
        self._switching = True
        try:
            if self._engine is not None:
                self._engine.stop()
                self._engine = None
            self.config = replace(self.config, task=task, engine=replace(
                self.config.engine, receiver=replace(self.config.engine.receiver, host=host, port=port)))
            self.task = task
            self._start_engine_on_port(timeout_s)
        finally:
            self._switching = False
        if had_source:
            self.start_source()

    def _start_engine_on_port(self, timeout_s: float) -> None:
        # The port was just freed by the old engine; the OS can take a moment to let it go.
        deadline = time.monotonic() + 5.0
        while True:
            try:
                self.start_engine(timeout_s)
                return
            except PortInUseError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    # -- scenes --------------------------------------------------------------------------------
    @property
    def claims(self) -> SeedClaims:
        """This session's claims on the current store's seeds (shared with other apps and ``collect``)."""
        if self._claims is None or self._claims.store_path != self.store_path:
            self._release_claims()
            self._claims = SeedClaims(self.store_path, self.task)
        return self._claims

    def _release_claims(self) -> None:
        if self._claims is not None:
            self._claims.release()
            self._claims = None

    def _first_seed(self) -> int:
        """The configured first seed, else the lowest seed that neither the store nor another recorder has."""
        if self.config.first_seed is not None:
            return self.claims.claim(self.config.first_seed)
        return self.claims.next()

    def _advance_seed(self) -> int:
        if self.seed is None:
            return self._first_seed()
        return self.claims.next(self.config.first_seed or 0)

    def _set_scene(self, seed: int) -> None:
        self.engine.request(p.ResetEpisode(seed=seed))
        self.seed = seed
        scene_ready = getattr(self._source, "scene_ready", None)
        if scene_ready is not None:  # the task operator starts each episode once its scene is set
            scene_ready(seed)
