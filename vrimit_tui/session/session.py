"""An operator's teleop session: the engine process, the hand source, the task's episodes and the store.

The operator app is a thin view over this object, and scenarios and benches drive the same one:
it turns an operator's intent (engage, record, save with a label, discard, next scene, home,
switch task) into engine commands, picks each episode's scene seed, and checks that the store
takes the task's demos before anything is recorded. It never ticks or steps anything itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.errors import ConfigError, RobotError, StoreError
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

    def command(self, name: str, timeout_s: float = 5.0, **kwargs: Any) -> Any: ...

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

    def command(self, name: str, timeout_s: float = 5.0, **kwargs: Any) -> Any:
        raise RobotError(f"this is a recorded snapshot: {name!r} cannot drive it")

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
        """Episodes this session saved, oldest first."""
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
        self._attach_video(engine.telemetry_name)

    def _attach_video(self, telemetry_name: str | None) -> None:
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
        self._video.attach(telemetry_name, self.task)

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

    def stop(self) -> None:
        """Stop the hand source and the engine. An episode still in memory is saved by the engine
        itself (labelled ``interrupted``): discard it first if it should go."""
        if self._source is not None:
            self._source.stop()
            self._source = None
        if self._video is not None:
            self._video.stop()
            self._video = None
        if self._engine is not None and self._owns_engine:
            self._engine.stop()
            self._engine = None
        self._release_claims()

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
        self.engine.command("engage" if engage else "release")
        return engage

    def engage(self) -> None:
        self.engine.command("engage")

    def release(self) -> None:
        self.engine.command("release")

    def toggle_recording(self) -> bool:
        """Start recording (refused while an unsaved episode is in memory) or stop it; True if it started."""
        t = self.snapshot()
        if t.recording:
            self.engine.command("record_stop")
            return False
        if t.has_episode:
            raise ConfigError("an unsaved episode is in memory: save it (s) or discard it (x) first")
        source = self.config.source or ("synthetic" if self.config.synthetic is not None else "operator")
        self.engine.command("record_start", operator=self.config.operator, source=source, store=str(self.store_path))
        return True

    def save(self, label: str = "", success: bool | None = None) -> str:
        """Save the episode in memory (stopping it if recording) with ``label``; then the next scene.

        ``success`` None lets the task judge. Returns the episode id.
        """
        if not self.snapshot().has_episode:
            raise ConfigError("nothing recorded to save: start a recording first (r)")
        episode_id = self.engine.command("save", timeout_s=30.0, store=str(self.store_path), label=label,
                                         success=success)
        self.saved_ids.append(episode_id)
        self._set_scene(self._advance_seed())
        return str(episode_id)

    def discard(self) -> None:
        """Throw the episode in memory away and set the same scene again, to retry it."""
        if not self.snapshot().has_episode:
            raise ConfigError("nothing recorded to discard")
        self.engine.command("discard")
        self._set_scene(self.seed if self.seed is not None else self._advance_seed())

    def new_episode(self) -> int:
        """Skip to the next scene (refused while an episode is in memory); returns its seed."""
        if self.snapshot().has_episode:
            raise ConfigError("an unsaved episode is in memory: save it (s) or discard it (x) first")
        seed = self._advance_seed()
        self._set_scene(seed)
        return seed

    def home(self) -> None:
        """Release the clutch and bring the arm smoothly back to its ready pose."""
        self.engine.command("home")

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
            except ConfigError as exc:
                if "already in use" not in exc.message or time.monotonic() > deadline:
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
        self.engine.command("reset_episode", seed=seed)
        self.seed = seed
        scene_ready = getattr(self._source, "scene_ready", None)
        if scene_ready is not None:  # the task operator starts each episode once its scene is set
            scene_ready(seed)
