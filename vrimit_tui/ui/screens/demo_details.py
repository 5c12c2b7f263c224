"""One episode up close: its metadata and quality figures, its joint trajectories, and a replay in its scene.

The replay is ``store.replay.replay_stored``: the episode's commands driven through the simulator
in the task's scene rebuilt from the episode's seed (the reach target, the cube). It runs in a
short-lived worker process at low priority (the app never steps a simulator itself), faster than
real time, and its frames are then played back in the arm view at real speed.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import multiprocessing
import time
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal
from textual.markup import escape
from textual.widgets import Header

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.jobs.process import quiet_background_worker
from vrimit_tui.store.episode import Episode, EpisodeInfo
from vrimit_tui.store.plot import joint_curves
from vrimit_tui.store.quality import jerk_text
from vrimit_tui.store.replay import DEFAULT_FRAME_HZ, ReplayFrames, ReplayResult, replay_stored
from vrimit_tui.store.store import DemoStore
from vrimit_tui.teleop.retarget import RetargetConfig
from vrimit_tui.ui.format import duration
from vrimit_tui.ui.screens.base import Key, OperatorScreen, bindings
from vrimit_tui.ui.widgets.arm_view import ArmView, Box
from vrimit_tui.ui.widgets.footer import FittingFooter
from vrimit_tui.ui.widgets.plot import PlotPanel, Series
from vrimit_tui.ui.widgets.textbox import TextBox

if TYPE_CHECKING:
    from vrimit_tui.viewer.replay import ReplayViewer

JOINT_COLORS = ("cyan", "yellow", "magenta", "green", "red", "blue")


def verdict_text(info: EpisodeInfo, frames: ReplayFrames) -> tuple[str, str]:
    """The task's verdict on the demo, and its style: the one it was saved with, or (not judged at saving)
    the replay's at its end."""
    success = info.success if info.success is not None else bool(frames.success[-1])
    judged = "" if info.success is not None else " (replay)"
    return (f"{info.task} succeeded{judged}", "bold green") if success else (f"{info.task} failed{judged}", "bold red")


def describe(info: EpisodeInfo, median_jerk_s3: float | None = None) -> Text:
    """The metadata and quality figures of an episode, in a few short lines; its jerk against the median of
    its store's kept demos of the task (``median_jerk_s3``)."""
    q = info.quality
    ok = {True: "yes", False: "no", None: "–"}[info.success]
    out = Text()
    out.append(f"{info.task} · seed {info.seed if info.seed is not None else '–'} · ")
    out.append(info.status, style="red" if info.status == "discarded" else "green")
    out.append(f" · success {ok}")
    out.append(f"\nlabel {info.label or '–'} · {info.operator or '–'} ({info.source})")
    out.append(f"\ncreated {info.created[:19].replace('T', ' ')} UTC", style="dim")
    out.append(f"\n{duration(info.duration_s)} · {info.n_pairs} pairs at {info.demo_rate_hz:g} Hz · "
               f"{info.n_ticks} ticks")
    jerk = jerk_text(q.jerk_rms_rad_s3, median_jerk_s3)
    out.append(f"\npath {q.path_length_rad:.3f} rad · jerk {jerk}")
    out.append(f"\nidle {100 * q.idle_fraction:.1f} % · hand lost {q.lost_s:.2f} s ({q.lost_pairs} pairs)")
    return out


def frame_telemetry(frames: ReplayFrames, k: int) -> Telemetry:
    """Frame ``k`` of a replay in the form the arm view draws (a snapshot of a clutch-engaged arm)."""
    empty = np.zeros(0)
    points = frames.arm_points_m[k]
    unit = np.array([0.0, 0.0, 0.0, 1.0])
    return Telemetry(
        t_ns=round(float(frames.t_s[k]) * 1e9), tick=k, rate_hz=frames.frame_hz, running=True, engaged=True,
        tracked=True, recording=False, pair_count=0, q_rad=frames.q_rad[k], q_cmd_rad=frames.q_rad[k],
        gripper_cmd=float(frames.gripper_open[k]), gripper_open=float(frames.gripper_open[k]), tcp_pos_m=points[-1],
        tcp_quat_xyzw=unit, target_pos_m=points[-1], target_quat_xyzw=unit, packet_rate_hz=0.0, received=0,
        accepted=0, drops={}, slots_total=0, slots_skipped=0, overruns=0, ik_faults=0, stage_us={}, total_us=empty,
        period_us=empty, late_us=empty, latency_us=empty, arm_points_m=points, goal_pos_m=frames.goal_pos_m[k],
        object_pos_m=frames.object_pos_m[k], success_now=bool(frames.success[k]),
    )


class DemoDetailsScreen(OperatorScreen):
    """See the module docstring. ``p`` plays and pauses the replay, ``b`` goes back to the demos."""

    SCREEN_NAME = "demo-details"
    KEYS: ClassVar[tuple[Key, ...]] = (
        Key("p", "play", "Play/pause", "play / pause the replay at real speed (from the start once it ended)"),
        Key("v", "view_3d", "3D", "play the replay in the 3D viewer (a browser page with a time slider)"),
        Key("b", "back", "Back", "back to the demos table (or Esc)"),
        Key("escape", "back", "Back", "back to the demos table", show=False),
    )
    BINDINGS: ClassVar = bindings(KEYS)

    def __init__(self, store: Path, info: EpisodeInfo, median_jerk_s3: float | None = None) -> None:
        super().__init__()
        self.store = store
        self.info = info
        self.median_jerk_s3 = median_jerk_s3
        self.episode: Episode | None = None
        self.frames: ReplayFrames | None = None
        self.result: ReplayResult | None = None
        self.replay_error: str | None = None
        self.frame = 0
        self.playing = False
        self._t0 = 0.0
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._replay_viewer: ReplayViewer | None = None

    def compose(self) -> ComposeResult:
        yield Header()
        with Horizontal(id="details-top"):
            yield TextBox(f"{self.info.id}", id="episode-meta")
            yield PlotPanel("Joints (rad)", id="joint-plot")
        r = self.host.session.config.engine.retarget
        yield ArmView(Box(tuple(r.workspace_min_m), tuple(r.workspace_max_m)), id="replay-arm", legend=False)
        yield FittingFooter()

    def on_mount(self) -> None:
        self.query_one("#episode-meta", TextBox).set(describe(self.info, self.median_jerk_s3))
        self.query_one("#joint-plot", PlotPanel).message("reading the episode…")
        self._set_replay_title("replaying in the simulator…")
        self.host.call_session("reading the episode", self._read, done=self._got_episode)
        self.run_worker(self._replay(), group="replay", exclusive=True)
        self.set_interval(1.0 / DEFAULT_FRAME_HZ, self._tick)

    def on_unmount(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        if self._replay_viewer is not None:
            self._replay_viewer.stop()
            self._replay_viewer = None

    def _read(self) -> Episode:
        with DemoStore.open(self.store) as store:
            return store.get_episode(self.info.id, with_raw=False)

    def _got_episode(self, episode: Episode) -> None:
        self.episode = episode
        plot = self.query_one("#joint-plot", PlotPanel)
        t, q, what = joint_curves(episode, max_points=4000)
        plot.border_title = f"Joints (rad): {what}"
        plot.plot([Series(f"q{j + 1}", t, q[:, j], JOINT_COLORS[j % len(JOINT_COLORS)]) for j in range(q.shape[1])],
                  x_label="t [s]")

    async def _replay(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._pool = concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx,
                                                            initializer=quiet_background_worker)
        try:
            future = self._pool.submit(replay_stored, self.store, self.info.id, DEFAULT_FRAME_HZ)
            self.result, self.frames = await asyncio.wrap_future(future)
        except Exception as exc:  # a replay that fails is said in its panel; the screen stays usable
            self.replay_error = f"{type(exc).__name__}: {getattr(exc, 'message', exc)}"
            self._set_replay_title(f"replay failed: {escape(self.replay_error)}")
            return
        finally:
            self._pool.shutdown(wait=False)
            self._pool = None
        self.frame = 0
        self._draw()

    # -- playback ------------------------------------------------------------------------------
    def action_play(self) -> None:
        frames = self.frames
        if frames is None:
            self.notify("the replay is still being computed" if self.replay_error is None else self.replay_error)
            return
        if self.playing:
            self.playing = False
        else:
            if self.frame >= len(frames) - 1:
                self.frame = 0
            self._t0 = time.monotonic() - float(frames.t_s[self.frame])
            self.playing = True
        self._draw()

    def _tick(self) -> None:
        frames = self.frames
        if not self.playing or frames is None:
            return
        t = time.monotonic() - self._t0
        self.frame = min(len(frames) - 1, int(np.searchsorted(frames.t_s, t, side="right")) - 1)
        if self.frame >= len(frames) - 1:
            self.playing = False
        self._draw()

    def _draw(self) -> None:
        frames = self.frames
        if frames is None:
            return
        k = self.frame
        state = "▶ playing" if self.playing else ("■ ended" if k >= len(frames) - 1 else "⏸ paused")
        success = " · success now" if frames.success[k] else ""
        scene = self.result.scene if self.result is not None and self.result.scene else "robot only (no scene)"
        parts = [f"{state} {duration(float(frames.t_s[k]))} / {duration(float(frames.t_s[-1]))}", f"{scene}{success}",
                 "p plays"]
        verdict, style = verdict_text(self.info, frames)
        arm = self.query_one("#replay-arm", ArmView)
        if len(" · ".join(parts)) + len(verdict) + 3 > arm.size.width - 6:
            parts.pop()  # the footer has p; the verdict stays whole
        self._set_replay_title(escape(" · ".join(parts)) + f" · [{style}]{escape(verdict)}[/]")
        self.query_one("#replay-arm", ArmView).show(frame_telemetry(frames, k), force=True)

    def _set_replay_title(self, text: str) -> None:
        self.query_one("#replay-arm", ArmView).border_subtitle = text

    def action_view_3d(self) -> None:
        frames = self.frames
        if frames is None:
            self.notify("the replay is still being computed" if self.replay_error is None else self.replay_error)
            return
        if self._replay_viewer is not None:
            self.notify(f"the replay is in the 3D viewer: {self._replay_viewer.url or 'starting…'}")
            return
        from vrimit_tui.viewer.config import ViewerConfig
        from vrimit_tui.viewer.replay import ReplayViewer

        live = self.host.config.viewer
        # Beside the live viewer: its port + 1 (forward that too over SSH), on loopback.
        port = live.port + 1 if live is not None and live.port else 0
        r = RetargetConfig()
        viewer = ReplayViewer(frames, ViewerConfig(port=port), self.info.task, self.info.seed,
                              f"{self.info.id} ({self.info.task}, seed {self.info.seed})",
                              (r.workspace_min_m, r.workspace_max_m))
        self._replay_viewer = viewer
        self.notify("starting the 3D replay (the meshes load in a few seconds)…")
        self.run_worker(self._serve_3d(viewer), group="replay-3d")

    async def _serve_3d(self, viewer: ReplayViewer) -> None:
        try:
            url = await asyncio.to_thread(viewer.start)
        except OSError as exc:
            self._replay_viewer = None
            self.notify(f"3D replay off: {exc}", severity="warning")
            return
        self.notify(f"3D replay: open {url}", timeout=10)

    def action_back(self) -> None:
        self.app.pop_screen()
