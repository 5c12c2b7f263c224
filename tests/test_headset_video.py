"""The headset view: the scene rendered from telemetry and streamed to a real WebRTC peer on loopback
(aiortc playing Hand Tracking Streamer's video client), beside a real engine that never waits for it."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.engine.process import EngineProcess
from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.protocol import encode_hts_head
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M
from vrimit_tui.headset.config import HeadsetVideoConfig
from vrimit_tui.headset.peer import HeadsetPeer
from vrimit_tui.headset.process import RENDER_NICE, HeadsetVideo
from vrimit_tui.headset.scene import OVERVIEW, RenderConfig, SceneMirror
from vrimit_tui.headset.server import FrameMaker, HeadsetVideoServer
from vrimit_tui.transforms import matrix_to_quat
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.waiting import wait_for

FIXTURE = Path(__file__).parent / "fixtures" / "telemetry-pick-idle.json"
FRAMES_DIR = Path(os.environ["VRIMIT_HEADSET_FRAMES"]) if os.environ.get("VRIMIT_HEADSET_FRAMES") else None
"""Where the pick test saves decoded frames as PNG (to look at them), when ``VRIMIT_HEADSET_FRAMES`` names one."""


def looking_at(eye: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The headset-frame orientation of a head at ``eye`` looking at ``at`` (its −Z forward, +Y up)."""
    z = (eye - at) / np.linalg.norm(eye - at)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return matrix_to_quat(np.column_stack([x, np.cross(z, x), z]))


class HeadStream(threading.Thread):
    """HTS's head pose lines at 30 Hz towards the engine, as the headset sends them beside the hands."""

    def __init__(self, target: tuple[str, int], pos_m: np.ndarray, quat_xyzw: np.ndarray) -> None:
        super().__init__(daemon=True)
        self.target, self.line = target, encode_hts_head(pos_m, quat_xyzw)
        self.stop = threading.Event()

    def run(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            while not self.stop.wait(1 / 30):
                tx.sendto(self.line, self.target)


def fixture_telemetry(**changes) -> Telemetry:
    t = Telemetry.from_json(json.loads(FIXTURE.read_text()))
    return replace(t, t_ns=time.time_ns(), **changes)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveTelemetry:
    """A telemetry the test changes while the server renders it."""

    def __init__(self, t: Telemetry) -> None:
        self.t = t

    def __call__(self) -> Telemetry:
        return replace(self.t, t_ns=time.time_ns())


def serve(telemetry, coro_fn, **config):
    """Run ``coro_fn(server)`` against an in-process video server on a free port."""

    async def main():
        server = HeadsetVideoServer(HeadsetVideoConfig(port=0, **config), telemetry)
        server.maker.task = "pick_place"
        await server.start()
        try:
            return await coro_fn(server)
        finally:
            await server.stop()

    return asyncio.run(main())


def patch(image: np.ndarray, cr: tuple[int, int], r: int = 7) -> np.ndarray:
    c, row = cr
    return image[max(0, row - r) : row + r + 1, max(0, c - r) : c + r + 1].astype(float)


def test_the_engine_and_the_session_import_nothing_of_the_media_stack() -> None:
    code = (
        "import sys; import vrimit_tui.engine.process, vrimit_tui.engine.engine, vrimit_tui.store.store, "
        "vrimit_tui.session.session, vrimit_tui.headset.config, vrimit_tui.tasks.registry; "
        "print(sorted(m for m in ('aiortc', 'av', 'cv2', 'websockets', 'hand_tracking_sdk') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]"


def test_signaling_and_frames_reach_the_peer_and_the_gripper_shows_in_them() -> None:
    live = LiveTelemetry(fixture_telemetry(gripper_open=1.0))
    scene = SceneMirror()
    tcp_px = scene.project(OVERVIEW, live.t.tcp_pos_m)
    scene.close()
    assert tcp_px is not None, "the TCP is out of the overview camera's view"

    async def run(server):
        async with HeadsetPeer(server.port) as peer:
            kinds = [m["type"] for m in peer.messages]
            opened = (await peer.frames(4))[-1]
            live.t = replace(live.t, gripper_open=0.0)
            closed = (await peer.frames(4))[-1]
        return kinds, opened, closed, server.stats.to_json()

    kinds, opened, closed, stats = serve(live, run, camera="overview")
    assert kinds[:3] == ["hello_ack", "video_state", "answer"]
    assert opened.shape == (360, 480, 3)
    at_gripper = np.abs(patch(opened, tcp_px) - patch(closed, tcp_px)).mean()
    corner = np.abs(opened[-40:, :40].astype(float) - closed[-40:, :40]).mean()
    assert at_gripper > 8.0 * max(corner, 1.0), (at_gripper, corner)
    assert stats["frames"] >= 8 and stats["client"].startswith("127.0.0.1:")


def test_overlay_text_is_drawn_and_follows_the_recording_state() -> None:
    t = fixture_telemetry(recording=False, has_episode=False)
    on = SceneMirror()
    on.update(t)
    bare = on.render(OVERVIEW)
    from vrimit_tui.headset.overlay import draw_overlay, overlay_lines

    idle = draw_overlay(bare.copy(), t, "pick_place", "overview")
    recording = draw_overlay(bare.copy(), replace(t, recording=True, recording_s=3.2), "pick_place", "overview")
    on.close()
    band = slice(0, 80)
    assert (idle[band].max(axis=2) > 200).sum() > 300, "no bright text in the overlay band"
    assert (idle[band].max(axis=2) > 200).sum() < 0.5 * idle[band].shape[0] * idle[band].shape[1]
    assert np.abs(idle[band].astype(int) - recording[band]).sum() > 0  # REC and its time are drawn
    np.testing.assert_array_equal(idle[100:], bare[100:])  # the scene below the band is untouched
    first, second, third = overlay_lines(replace(t, recording=True, recording_s=3.2), "pick_place", "head")
    assert first[0].startswith("REC") and "ENGAGED" in first[0] and "[head]" in first[0]
    assert second[0] == "pick_place: approach"
    assert "cube" in third[0] and "goal" in third[0] and "cm" in third[0]


def test_a_headset_can_leave_and_come_back() -> None:
    live = LiveTelemetry(fixture_telemetry())

    async def run(server):
        async with HeadsetPeer(server.port, "first") as peer:
            await peer.frames(2)
        for _ in range(100):
            if server.stats.state == "waiting":
                break
            await asyncio.sleep(0.05)
        left = server.stats.state
        async with HeadsetPeer(server.port, "second") as peer:
            again = await peer.frames(2)
        return left, again

    left, again = serve(live, run)
    assert left == "waiting" and len(again) == 2


class StalledHeadset(threading.Thread):
    """A headset that negotiates, takes a few frames and then freezes (its whole event loop blocks, as a
    Quest's app does when it hangs or its Wi-Fi drops): it reads nothing, answers nothing, says no goodbye."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port, self.playing, self.release = port, threading.Event(), threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        async def main():
            async with HeadsetPeer(self.port, "stalled") as peer:
                await peer.frames(2)
                self.playing.set()
                self.release.wait(60)  # blocks this loop: nothing of this headset runs meanwhile

        try:
            asyncio.run(main())
        except BaseException as exc:  # the server closed it while it was frozen: expected
            self.error = exc


def test_a_stalled_headset_is_replaced_by_the_next_that_starts_the_video() -> None:
    live = LiveTelemetry(fixture_telemetry())

    async def run(server):
        stalled = StalledHeadset(server.port)
        stalled.start()
        while not stalled.playing.is_set():
            await asyncio.sleep(0.05)
        try:
            async with HeadsetPeer(server.port, "next") as peer:
                frames = await peer.frames(3)
                state = server.stats.state
        finally:
            stalled.release.set()
            await asyncio.get_running_loop().run_in_executor(None, stalled.join, 30)
        return frames, state

    frames, state = serve(live, run)
    assert len(frames) == 3 and frames[-1].shape == (360, 480, 3)
    assert state == "playing"


def test_every_thread_of_the_renderer_runs_at_its_priority_the_encoders_too() -> None:
    with HeadsetVideo(HeadsetVideoConfig(port=0, render=RenderConfig(160, 120))) as video:
        video.attach(None, "pick_place")

        async def run():
            async with HeadsetPeer(video.port) as peer:
                await peer.frames(3)  # the encoder's and the sender's threads exist now
                return [int(t) for t in os.listdir(f"/proc/{video.pid}/task")]

        threads = asyncio.run(run())
        policies = {os.sched_getscheduler(t) for t in threads}
        nices = {os.getpriority(os.PRIO_PROCESS, t) for t in threads}
    assert len(threads) > 3
    assert policies == {os.SCHED_BATCH}
    assert nices == {max(RENDER_NICE, os.getpriority(os.PRIO_PROCESS, 0))}


def test_the_view_gives_way_to_a_late_engine_only_when_the_engine_is_not_real_time() -> None:
    base, slots = fixture_telemetry(), [0]

    def late_engine() -> Telemetry:  # half its ticks late, the counters advancing as a running engine's
        slots[0] += 500
        return replace(base, t_ns=time.time_ns(), slots_total=slots[0], late_ticks=slots[0] // 2, slots_skipped=0)

    maker = FrameMaker(HeadsetVideoConfig(port=0, render=RenderConfig(160, 120)), late_engine)
    rates = {}
    try:
        for realtime in (False, True):
            maker.adapt_to(realtime=realtime)
            if maker.governor is not None:
                maker.governor.window_s = 0.3
            for _ in range(5):
                maker.make()
                time.sleep(0.35)
            rates[realtime] = maker.fps
    finally:
        maker.scene.close()
    assert rates[False] < maker.config.fps / 2, "the view kept its rate while a normal-scheduled engine was late"
    assert rates[True] == maker.config.fps, "the view was cut for a real-time engine it does not disturb"


def test_a_client_outside_the_allow_list_is_refused() -> None:
    async def run(server):
        with pytest.raises(Exception):  # noqa: B017 - closed by the server before hello_ack
            async with HeadsetPeer(server.port):
                pass
        return server.stats.client

    assert serve(LiveTelemetry(fixture_telemetry()), run, allow_sources=("10.99.0.0/16",)) == ""


def test_beyond_loopback_needs_an_allow_list_and_a_taken_port_is_one_line() -> None:
    with pytest.raises(ConfigError, match="allow-list"):
        HeadsetVideoConfig(host="0.0.0.0")
    HeadsetVideoConfig(host="0.0.0.0", allow_sources=("192.168.1.0/24",))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        video = HeadsetVideo(HeadsetVideoConfig(port=port, render=RenderConfig(160, 120)))
        video.start()
        with pytest.raises(ConfigError, match="already in use") as err:
            video.wait_ready()
        video.stop()
    assert "\n" not in str(err.value)
    out = subprocess.run(
        [sys.executable, "-m", "vrimit_tui", "--headset-video", "0.0.0.0:8765"],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    assert out.returncode == 2 and "--allow" in out.stderr and "Traceback" not in out.stderr


def test_the_stream_follows_the_synthetic_operators_pick_and_the_engine_keeps_running(tmp_path: Path) -> None:
    from vrimit_tui.operators.synthetic import TaskOperator, telemetry_reader

    cfg = replace(EngineConfig(), receiver=ReceiverConfig(port=0))
    start = np.array(DEFAULT_CENTER_M["right"])
    # The operator's head 30 cm to the right of the hand, 30 cm above it, 10 cm behind, looking at the table
    # below the hand (headset frame: +X right, +Y up, +Z back).
    head_xr = start + [0.30, 0.30, 0.10]
    head_quat = looking_at(head_xr, start + [0.0, -0.10, 0.0])
    seed = 3
    with EngineProcess(cfg, task="pick_place") as engine, HeadsetVideo(HeadsetVideoConfig(port=0)) as video:
        engine.command("reset_episode", seed=seed)
        operator = TaskOperator("pick_place", engine.address, telemetry_reader(engine.snapshot), seed=seed)
        operator.start()
        heads = HeadStream(engine.address, head_xr, head_quat)
        heads.start()
        video.attach(engine.telemetry_name, "pick_place")
        engine.command("record_start", operator="tester", store=str(tmp_path / "s.zarr"))
        operator.scene_ready(seed)
        before = engine.snapshot()
        saved: list[tuple[np.ndarray, Telemetry]] = []
        lifted_z = [before.object_pos_m[2]]
        cameras = set()

        changes: list[float] = []

        async def run() -> None:
            async with HeadsetPeer(video.port) as peer:
                t0, previous, n = time.monotonic(), None, 0
                while not operator.finished and time.monotonic() - t0 < 90.0:
                    frame, t, n = await peer.frame(), engine.snapshot(), n + 1
                    lifted_z.append(t.object_pos_m[2])
                    if previous is not None:
                        changes.append(np.abs(frame.astype(float) - previous).mean())
                    previous = frame
                    # The head camera for 3 s, then the overview for 3 s, and so on.
                    camera = "head" if int((time.monotonic() - t0) / 3.0) % 2 == 0 else "overview"
                    if camera != video.camera:
                        video.set_camera(camera)
                    cameras.add(camera)
                    if not saved or t.recording_s - saved[-1][1].recording_s >= 0.75:
                        saved.append((frame, t))

        try:
            asyncio.run(run())
            after = engine.snapshot()
            stats = wait_for(lambda: (s := video.stats()).get("state") == "waiting" and s, 10, "the headset to leave")
        finally:
            operator.stop()
            heads.stop.set()
    assert operator.finished, f"the operator did not finish its pick (phase {operator.phase!r})"
    assert max(changes) > 2.0, "the frames never changed while the arm moved"
    assert after.tick - before.tick > 0.5 * (after.t_ns - before.t_ns) * 1e-9 * cfg.rate_hz
    assert np.isfinite(after.head_pos_m).all() and cameras == {"overview", "head"}
    assert stats["frames"] > len(changes)
    lifted_cm = (max(lifted_z) - before.object_pos_m[2]) * 100  # the operator misses some on purpose: not judged
    print(
        f"{len(changes) + 1} frames over {after.recording_s:.1f} s, cube lifted {lifted_cm:.1f} cm, {len(saved)} saved"
    )
    if FRAMES_DIR is not None:
        import cv2

        FRAMES_DIR.mkdir(parents=True, exist_ok=True)
        for k, (image, t) in enumerate(saved):
            name = f"frame-{k:02d}-{t.recording_s:04.1f}s.png"
            cv2.imwrite(str(FRAMES_DIR / name), image[:, :, ::-1])


async def test_the_app_serves_the_headset_shows_its_client_and_switches_the_camera(tmp_path: Path) -> None:
    from ui_helpers import START_TIMEOUT_S, app_config, wait_engaged, wait_until

    from vrimit_tui.ui import make_app
    from vrimit_tui.ui.widgets.connection import ConnectionPanel

    config = app_config(tmp_path / "s.zarr", task="pick_place")
    config = replace(config, session=replace(config.session, headset_video=HeadsetVideoConfig(port=0)))
    app = make_app(config)
    async with app.run_test(size=(120, 40)) as pilot:
        await wait_engaged(pilot)
        panel = app.screen.query_one("#connection-wide", ConnectionPanel)
        await wait_until(pilot, lambda: "waiting for HTS" in panel.text, START_TIMEOUT_S, "the headset video to wait")
        port = app.session.video_stats()["port"]
        async with HeadsetPeer(port) as peer:
            await peer.frames(3)
            await wait_until(
                pilot,
                lambda: "headset 127.0.0.1:" in panel.text and "fps" in panel.text,
                START_TIMEOUT_S,
                "the panel to show the headset",
            )
            await press_keys(pilot, "v")
            await peer.frames(3)
            await wait_until(
                pilot, lambda: app.session.video_stats().get("camera") == "overview", 10, "the overview camera"
            )
    assert app.session.video_stats() is not None
