"""The headset video service: HTS's SDK ``VideoService`` fed by our renderer, with access control and stats.

Runs on an asyncio loop in the renderer's own process (``headset/process.py``). ``FrameMaker`` reads the
engine's telemetry (a copy, never a wait), mirrors and renders the scene, draws the overlay; a single
worker thread runs it so the loop keeps signaling and sending while a frame renders. The SDK's
``sender_factory`` seam returns a ``VideoWebRTCSender`` over a ``TelemetrySource`` of ours.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import av
import numpy as np
from hand_tracking_sdk.video import VideoService, VideoServiceConfig
from hand_tracking_sdk.video.signaling import SignalingConnection
from hand_tracking_sdk.video.sources import VideoFormat, VideoSourceAdapter
from hand_tracking_sdk.video.webrtc_sender import VideoWebRTCSender

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.headset.config import HeadsetVideoConfig
from vrimit_tui.headset.governor import FrameRateGovernor
from vrimit_tui.headset.overlay import draw_overlay
from vrimit_tui.headset.scene import OVERVIEW, SceneMirror, head_camera

HEAD_POSE_MAX_AGE_S = 1.0
"""A head pose older than this no longer places the camera: the overview takes over [s]."""
_WINDOW = 256  # frames kept for the rolling statistics


class FrameMaker:
    """Telemetry → RGB frame (scene mirror, camera choice, overlay); used from one worker thread only."""

    def __init__(self, config: HeadsetVideoConfig, read: Callable[[], Telemetry | None]) -> None:
        self.config = config
        self.read = read
        self.task = ""
        self.camera_mode = config.camera
        self.scene = SceneMirror(config.render)
        self.governor: FrameRateGovernor | None = None
        self.adapt_to(realtime=False)
        self._blank = np.zeros((config.render.height, config.render.width, 3), dtype=np.uint8)

    def adapt_to(self, realtime: bool) -> None:
        """A governor for an engine without real-time scheduling (any CPU-bound neighbour costs it on-time);
        none for a real-time one, which the renderer was measured not to disturb: there a late loop is
        other load's doing, and cutting the view would cost the operator for nothing."""
        self.governor = FrameRateGovernor(self.config.fps) if self.config.adapt and not realtime else None

    @property
    def fps(self) -> float:
        """The rate to render at now: the governor's, or the configured one."""
        governor = self.governor  # swapped by adapt_to on the loop's thread
        return governor.fps if governor is not None else self.config.fps

    def make(self) -> tuple[np.ndarray, int, str]:
        """One frame, the telemetry time [ns, wall clock] it shows (0 = no engine), and the camera used."""
        t = self.read()
        if t is None:
            return self._blank.copy(), 0, "no engine"
        governor = self.governor
        if governor is not None:
            governor.observe(t.counters(), time.monotonic())
        self.scene.update(t)
        camera = OVERVIEW
        if (
            self.camera_mode == "head"
            and t.head_sample_ns
            and time.time_ns() - t.head_sample_ns < HEAD_POSE_MAX_AGE_S * 1e9
        ):
            camera = head_camera(t) or OVERVIEW
        image = self.scene.render(camera)
        if self.config.overlay:
            draw_overlay(image, t, self.task or "free", camera.source)
        return image, t.t_ns, camera.source


class VideoStats:
    """What the app's Connection panel shows: the client, its state, fps delivered, frame age, render time."""

    def __init__(self, fps_max: float = 0.0) -> None:
        self.fps_max = fps_max
        """The rate asked for; the governor's cap is at most this [Hz]."""
        self.client: str = ""
        self.state: str = "waiting"
        self.frames = 0
        self.sent_ns: deque[int] = deque(maxlen=_WINDOW)
        self.age_ms: deque[float] = deque(maxlen=_WINDOW)
        self.render_ms: deque[float] = deque(maxlen=_WINDOW)
        self.camera = ""
        self.fps_cap = 0.0
        """The render rate the governor allows now [Hz]."""

    def to_json(self) -> dict[str, Any]:
        now = time.time_ns()
        recent = [t for t in self.sent_ns if now - t < 2e9]
        ages = np.array(self.age_ms) if self.age_ms else np.array([np.nan])
        renders = np.array(self.render_ms) if self.render_ms else np.array([np.nan])
        return {
            "client": self.client,
            "state": self.state,
            "frames": self.frames,
            "fps": len(recent) / 2.0,
            "age_ms_p50": float(np.median(ages)),
            "age_ms_p99": float(np.percentile(ages, 99)),
            "render_ms_p50": float(np.median(renders)),
            "camera": self.camera,
            "fps_cap": self.fps_cap,
            "fps_max": self.fps_max,
        }


class TelemetrySource(VideoSourceAdapter):
    """The SDK's source seam: paced at ``fps``, each frame rendered on the maker's worker thread."""

    def __init__(self, maker: FrameMaker, worker: ThreadPoolExecutor, stats: VideoStats) -> None:
        self._maker, self._worker, self._stats = maker, worker, stats
        c = maker.config
        self._format = VideoFormat(width=c.render.width, height=c.render.height, fps=round(c.fps))
        self._next_ns = 0

    async def start(self) -> None:
        self._next_ns = time.monotonic_ns()

    async def stop(self) -> None:
        return None

    def get_format(self) -> VideoFormat:
        return self._format

    async def next_frame(self) -> Any:
        wait_ns = self._next_ns - time.monotonic_ns()
        if wait_ns > 0:
            await asyncio.sleep(wait_ns * 1e-9)
        self._next_ns = max(self._next_ns + round(1e9 / self._maker.fps), time.monotonic_ns())
        t0 = time.perf_counter_ns()
        image, state_ns, camera = await asyncio.get_running_loop().run_in_executor(self._worker, self._maker.make)
        s = self._stats
        s.render_ms.append((time.perf_counter_ns() - t0) * 1e-6)
        now = time.time_ns()
        if state_ns:
            s.age_ms.append((now - state_ns) * 1e-6)
        s.sent_ns.append(now)
        s.frames += 1
        s.camera = camera
        s.fps_cap = self._maker.fps
        return av.VideoFrame.from_ndarray(image, format="rgb24")


class _Service(VideoService):
    """The SDK's service, with the hand stream's access rule and one client at a time tracked for stats.

    It overrides the SDK's connection callbacks (``hand-tracking-sdk`` 1.1): a client outside the
    allow-list is closed unheard, only the client that started the video stops it by leaving, and a
    headset that starts the video while another holds it takes over (the SDK would renegotiate the held
    sender and fail): the one before may have stalled, a Quest that lost its Wi-Fi and came back.
    """

    def __init__(self, video: HeadsetVideoConfig, stats: VideoStats, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._vconfig = video
        self._stats = stats
        self._refused: set[int] = set()

    async def _on_connect(self, connection: SignalingConnection) -> None:
        remote = getattr(connection.websocket, "remote_address", None) or ("", 0)
        if not self._vconfig.allows(str(remote[0])):
            self._refused.add(id(connection))
            await connection.websocket.close(code=1008, reason="source not allowed")
            return
        self._stats.client = f"{remote[0]}:{remote[1]}"
        self._stats.state = "connected"

    async def _on_message(self, connection: SignalingConnection, message: Any) -> None:
        if id(connection) in self._refused:
            return
        if message.type == "start_video" and self._active_connection not in (None, connection):
            await self._replace(self._active_connection)
        if message.type == "offer":
            self._stats.state = "negotiating"
        await super()._on_message(connection, message)
        if message.type == "offer" and self._sender is not None:
            self._stats.state = "playing"
        elif message.type == "stop_video":
            self._stats.state = "stopped"

    async def _replace(self, held: SignalingConnection) -> None:
        """Stop the stream the ``held`` connection started and close it (it never blocks on a stalled peer)."""
        self._active_connection = None
        await self._stop_sender()
        self._stats.state = "replaced"
        with contextlib.suppress(Exception):  # whatever state its socket is in, it is done with
            await asyncio.wait_for(held.websocket.close(code=1000, reason="another headset took over"), 1.0)

    async def _on_disconnect(self, connection: SignalingConnection) -> None:
        if id(connection) in self._refused:
            self._refused.discard(id(connection))
            return
        if self._active_connection is not None and connection is not self._active_connection:
            return
        await super()._on_disconnect(connection)
        self._active_connection = None
        self._stats.client, self._stats.state = "", "waiting"


class HeadsetVideoServer:
    """Owns the service, the frame maker and its worker; ``start``/``stop`` on the running asyncio loop."""

    def __init__(self, config: HeadsetVideoConfig, read: Callable[[], Telemetry | None]) -> None:
        self.config = config
        self.stats = VideoStats(config.fps)
        self.maker = FrameMaker(config, read)
        self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="headset-render")
        """The one thread that renders (and re-attaches the telemetry, so no frame reads a closed buffer)."""
        self._service = _Service(
            config,
            self.stats,
            config=VideoServiceConfig(
                signaling_host=config.host, signaling_port=config.port, source="test", preset="480p"
            ),
            sender_factory=self._sender,
        )

    def _sender(self, _source: VideoSourceAdapter, _session_id: str, _fps: int) -> VideoWebRTCSender:
        return VideoWebRTCSender(source=TelemetrySource(self.maker, self.worker, self.stats))

    @property
    def port(self) -> int:
        """The bound port (the one the OS picked when the config says 0)."""
        server = self._service._signaling._server
        return int(next(iter(server.sockets)).getsockname()[1]) if server is not None else self.config.port

    async def start(self) -> None:
        """Listen; raises OSError when the port is taken."""
        await self._service.start()

    async def stop(self) -> None:
        await self._service.stop()
        self.worker.shutdown(wait=True)
        self.maker.scene.close()
