"""The 3D viewer's page in a real browser (Debian's chromium, headless, software WebGL, driven by playwright)
against a real engine process moved by the real synthetic hand over UDP: the page connects and shows the
poses the engine publishes, the scene's link poses are the engine's, and closing the browser leaves the
engine running. Software WebGL on a busy 2-core machine takes tens of seconds a screenshot."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.hand.receiver import ReceiverConfig
from vrimit_tui.robot.model import ARM_POINTS
from vrimit_tui.session import SessionConfig, SyntheticConfig, TeleopSession
from vrimit_tui.teleop.retarget import RetargetConfig
from vrimit_tui.viewer.browser import HeadlessPage, browser_available
from vrimit_tui.viewer.config import ViewerConfig
from vrimit_tui.viewer.live import LiveViewer
from vrimit_tui.waiting import wait_for

pytestmark = pytest.mark.skipif(browser_available() is not None, reason=str(browser_available()))
LINKS = {"base": "link_base", "shoulder": "link1", "elbow": "link3", "wrist": "link4", "flange": "link6",
         "gripper": "xarm_gripper_base_link", "tcp": "tcp"}
GRASP_SHOT = os.environ.get("VRIMIT_GRASP_SHOT")
"""Where to keep a screenshot of the page during a grasp (unset: none is kept)."""


@pytest.fixture
def session(tmp_path: Path):
    config = SessionConfig(engine=EngineConfig(receiver=ReceiverConfig(port=0)), task="pick_place",
                           store=tmp_path / "s.zarr", synthetic=SyntheticConfig(path="circle"), first_seed=3)
    s = TeleopSession(config)
    s.start()
    try:
        wait_for(lambda: s.snapshot().engaged, 90, "the synthetic hand to engage")
        yield s
    finally:
        s.stop()


def test_the_page_follows_the_moving_arm_and_closing_it_changes_nothing_in_the_loop(session) -> None:
    r = RetargetConfig()
    # 2 redraws a second: a software-rendered page on two busy cores keeps up with that, not with 30.
    viewer = LiveViewer(ViewerConfig(port=0, rate_hz=2.0), session.snapshot, lambda: "pick_place",
                        (r.workspace_min_m, r.workspace_max_m))
    viewer.start()
    try:
        assert viewer.ready.wait(300) and viewer.notice is None, viewer.notice
        with HeadlessPage(viewer.url, width=320, height=240) as page:
            page.wait_connected()
            assert wait_for(lambda: viewer.server.get_clients(), 60, "the page's websocket")
            first = page.screenshot()
            stamp = page.stamp_ms()
            tcp0 = session.snapshot().tcp_pos_m
            wait_for(lambda: np.linalg.norm(session.snapshot().tcp_pos_m - tcp0) > 0.02, 30, "the arm to move")
            second = page.screenshot(Path(GRASP_SHOT) if GRASP_SHOT else None)
            assert page.stamp_ms() > stamp, "the page shows newer poses"
            assert first != second, "the picture follows the moving arm"
            with viewer.lock:  # the scene and the snapshot it drew, read together
                links, t = viewer.scene.link_positions_m(), viewer.last_telemetry
            for point, link in LINKS.items():
                err = float(np.linalg.norm(links[link] - t.arm_points_m[ARM_POINTS.index(point)]))
                assert err < 0.001, f"{link} is {1000 * err:.3f} mm from the engine's"
        wait_for(lambda: not viewer.server.get_clients(), 30, "the closed page to disconnect")
        before = session.snapshot()
        frames = viewer.frames
        time.sleep(2.0)
        after = session.snapshot()
        assert session.engine.alive and after.tick > before.tick and after.running, "the engine keeps ticking"
        assert viewer.frames > frames, "the viewer keeps serving with no page open"
    finally:
        viewer.stop()
    assert session.engine.alive
