"""The 3D viewer's server side: its address and access rule, a port in use, the app's header, and the arm's
link poses in the scene against the engine's (real viser server on a free port, real URDF meshes)."""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.errors import ConfigError
from vrimit_tui.robot.model import ARM_POINTS
from vrimit_tui.session.config import SessionConfig
from vrimit_tui.session.session import ReplayEngine
from vrimit_tui.ui import AppConfig, make_app
from vrimit_tui.ui.screens.teleop import TeleopScreen
from vrimit_tui.viewer.config import ViewerConfig, parse_viewer_address
from vrimit_tui.viewer.forward import AllowListForwarder
from vrimit_tui.viewer.live import LiveViewer

FIXTURES = Path(__file__).resolve().parent / "fixtures"
WORKSPACE = ((0.15, -0.30, 0.02), (0.60, 0.30, 0.50))
LINKS = {"base": "link_base", "shoulder": "link1", "elbow": "link3", "wrist": "link4", "flange": "link6",
         "gripper": "xarm_gripper_base_link", "tcp": "tcp"}
"""ARM_POINTS that are link frame origins (the fingers' are centres of mass), by URDF link."""


def _telemetry(name: str = "telemetry-pick-lifted.json") -> Telemetry:
    return Telemetry.from_json(json.loads((FIXTURES / name).read_text()))


def test_addresses_and_the_rule_beyond_loopback() -> None:
    assert parse_viewer_address("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_viewer_address(":0") == ("127.0.0.1", 0)
    assert parse_viewer_address("[::1]:9") == ("::1", 9)
    with pytest.raises(ConfigError, match="HOST:PORT"):
        parse_viewer_address("localhost:http")
    with pytest.raises(ConfigError, match="--viewer-allow"):
        ViewerConfig(host="0.0.0.0", port=8080)
    with pytest.raises(ConfigError, match="not an address"):
        ViewerConfig(host="0.0.0.0", allow=("10.0.0.0/33",))
    assert ViewerConfig(host="0.0.0.0", allow=("10.0.0.0/8",)).networks()[0].num_addresses == 2**24


def test_the_forwarder_admits_only_the_allow_list() -> None:
    upstream = socket.create_server(("127.0.0.1", 0))

    def echo() -> None:
        conn, _ = upstream.accept()
        with conn:
            conn.sendall(conn.recv(100).upper())

    threading.Thread(target=echo, daemon=True).start()
    cfg_refuse = ViewerConfig(host="0.0.0.0", port=0, allow=("10.0.0.0/8",))
    door = AllowListForwarder(("127.0.0.1", 0), upstream.getsockname(), cfg_refuse.networks())
    door.start()
    try:
        with socket.create_connection(("127.0.0.1", door.port), timeout=5) as c:
            assert c.recv(10) == b""  # closed at once
        assert door.refused == 1
        door.networks = ViewerConfig(host="0.0.0.0", port=0, allow=("127.0.0.0/8",)).networks()
        with socket.create_connection(("127.0.0.1", door.port), timeout=5) as c:
            c.sendall(b"hello")
            assert c.recv(10) == b"HELLO"
    finally:
        door.stop()
        upstream.close()


def test_a_port_in_use_is_a_one_line_notice() -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        viewer = LiveViewer(ViewerConfig(port=port), _telemetry, lambda: "pick_place", WORKSPACE)
        viewer.start()
        assert viewer.ready.is_set() and viewer.url is None
        assert viewer.notice is not None and f"127.0.0.1:{port} is in use" in viewer.notice
        assert "\n" not in viewer.notice
        viewer.stop()


def test_the_scene_poses_the_arms_links_where_the_engine_has_them() -> None:
    t = _telemetry()
    viewer = LiveViewer(ViewerConfig(port=0), lambda: t, lambda: "pick_place", WORKSPACE)
    viewer.start()
    try:
        assert viewer.ready.wait(120) and viewer.notice is None, viewer.notice
        deadline = time.monotonic() + 10
        while viewer.frames < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert viewer.frames >= 1
        page = urllib.request.urlopen(viewer.url, timeout=10).read()
        assert b"<html" in page
        links = viewer.scene.link_positions_m()
        for point, link in LINKS.items():
            err = np.linalg.norm(links[link] - t.arm_points_m[ARM_POINTS.index(point)])
            assert err < 0.001, (link, err)
        scene = viewer.scene
        assert scene.cube.visible and scene.place.visible and not scene.target.visible
        np.testing.assert_allclose(scene.cube.position, t.object_pos_m, atol=1e-6)
        np.testing.assert_allclose(scene.place.position, t.goal_pos_m, atol=1e-6)
        assert scene.hand_points.visible and "lifted" in scene.status.content
    finally:
        viewer.stop()


async def test_the_app_starts_the_viewer_and_its_header_shows_the_url() -> None:
    config = AppConfig(session=SessionConfig(task="pick_place"), viewer=ViewerConfig(port=0))
    app = make_app(config, engine=ReplayEngine(_telemetry()), store=Path("store-that-does-not-exist.zarr"))
    async with app.run_test(size=(80, 24)) as pilot:
        deadline = time.monotonic() + 120
        while (app.viewer is None or not app.viewer.ready.is_set() or not isinstance(app.screen, TeleopScreen)
               or "3D" not in app.sub_title) and time.monotonic() < deadline:
            await pilot.pause(0.1)
        # At 80 columns the header drops the URL's http:// rather than cut the address.
        assert app.viewer.url and f"3D {app.viewer.url.removeprefix('http://')}" in app.sub_title
        assert b"<html" in urllib.request.urlopen(app.viewer.url, timeout=10).read()
    assert app.viewer.server is None  # the app's end stops the viewer


def test_an_episode_replays_in_3d_with_a_time_slider() -> None:
    from vrimit_tui.store.replay import replay_stored
    from vrimit_tui.store.store import DemoStore
    from vrimit_tui.viewer.replay import ReplayViewer

    store = Path(__file__).resolve().parents[1] / "scenarios" / "fixtures" / "reach-4.zarr"
    with DemoStore.open(store) as demos:
        info = demos.episodes()[0]
    _result, frames = replay_stored(store, info.id)
    viewer = ReplayViewer(frames, ViewerConfig(port=0), info.task, info.seed, info.id, WORKSPACE)
    try:
        url = viewer.start()
        assert b"<html" in urllib.request.urlopen(url, timeout=10).read()
        viewer.playing.value = False
        last = len(frames) - 1
        viewer.slider.value = float(frames.t_s[last])  # as the page's slider does
        deadline = time.monotonic() + 10
        while viewer.index != last and time.monotonic() < deadline:
            time.sleep(0.05)
        assert viewer.index == last
        links = viewer.scene.link_positions_m()
        for point, link in LINKS.items():
            assert np.linalg.norm(links[link] - frames.arm_points_m[last, ARM_POINTS.index(point)]) < 0.001
        assert viewer.scene.target.visible and not viewer.scene.cube.visible
        np.testing.assert_allclose(viewer.scene.target.position, frames.goal_pos_m[last], atol=1e-6)
    finally:
        viewer.stop()
