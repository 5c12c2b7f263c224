"""Replay in 3D: a recorded episode played in the live viewer's scene, with a time slider and play/pause.

The frames come from ``store.replay.replay_frames``: the episode's full-rate commanded trajectory driven
through PyBullet in its task's scene rebuilt from its seed, ``DEFAULT_FRAME_HZ`` frames per second, so
the cube moves as it did. A thread of its own plays them at real speed while "play" is ticked.
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np

from vrimit_tui.robot.model import ARM_POINTS
from vrimit_tui.store.replay import ReplayFrames
from vrimit_tui.viewer.config import ViewerConfig
from vrimit_tui.viewer.live import port_in_use, quiet_viser

_TCP = ARM_POINTS.index("tcp")


class ReplayViewer:
    """``start()`` serves the page (seconds: the URL's meshes load); ``show(k)`` draws frame ``k``."""

    def __init__(self, frames: ReplayFrames, config: ViewerConfig, task: str, seed: int | None, title: str,
                 workspace: tuple[tuple[float, ...], tuple[float, ...]]) -> None:
        if len(frames) == 0:
            raise ValueError("an episode replay without frames")
        self.frames, self.config, self.task, self.seed, self.title = frames, config, task, seed, title
        self.workspace = workspace
        self.url: str | None = None
        self.index = 0
        self.server = None
        self.scene = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> str:
        """Serve the page and return its URL (the port in use is an error: pick another)."""
        import viser

        from vrimit_tui.viewer.scene import ArmScene, load_urdf

        c = self.config
        if port_in_use(c.host, c.port):
            raise OSError(f"{c.host}:{c.port} is in use (--viewer HOST:PORT picks another)")
        urdf = load_urdf()
        with quiet_viser():
            self.server = viser.ViserServer(host=c.host, port=c.port, verbose=False)
        self.url = ViewerConfig(host=c.host, port=self.server.get_port()).url
        self.scene = ArmScene(self.server, urdf, self.workspace, trail_s=c.trail_s)
        gui = self.server.gui
        gui.add_markdown(f"**replay** {self.title}")
        n = len(self.frames)
        self.slider = gui.add_slider("time [s]", min=0.0, max=float(self.frames.t_s[-1]),
                                     step=float(1.0 / self.frames.frame_hz), initial_value=0.0)
        self.playing = gui.add_checkbox("play", initial_value=True)

        @self.slider.on_update
        def _(_event: object) -> None:
            k = int(np.clip(np.searchsorted(self.frames.t_s, self.slider.value - 1e-9), 0, n - 1))
            if k != self.index:
                self.show(k)

        self.show(0)
        self._thread = threading.Thread(target=self._play, name="vrimit-replay", daemon=True)
        self._thread.start()
        return self.url

    def frame(self, k: int):
        """The ``ViewFrame`` of replay frame ``k``."""
        from vrimit_tui.viewer.scene import ViewFrame

        f = self.frames
        return ViewFrame(t_ns=int(f.t_s[k] * 1e9), q_rad=f.q_rad[k], q_cmd_rad=f.q_rad[k],
                         gripper_open=float(f.gripper_open[k]), tcp_pos_m=f.arm_points_m[k, _TCP],
                         goal_pos_m=f.goal_pos_m[k], object_pos_m=f.object_pos_m[k], clutch="released",
                         success=bool(f.success[k]), phase="replay", task=self.task, seed=self.seed,
                         recording="replay", recording_s=float(f.t_s[k]))

    def show(self, k: int) -> None:
        self.index = k
        self.scene.update(self.frame(k))

    def _play(self) -> None:
        period = 1.0 / self.frames.frame_hz
        while not self._stop.wait(period):
            if not self.playing.value:
                continue
            k = (self.index + 1) % len(self.frames)
            with contextlib.suppress(Exception):  # a page closing mid-update must not end the replay
                self.show(k)
                self.slider.value = float(self.frames.t_s[k])

    def wait(self) -> None:
        """Block until ``stop`` (Ctrl-C in ``vrimit demos view``)."""
        while not self._stop.wait(0.5):
            pass

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.server is not None:
            with contextlib.suppress(Exception), quiet_viser():
                self.server.stop()
            self.server = None
