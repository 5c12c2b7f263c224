"""The app's synthetic operator (``vrimit --synthetic``): a person who does each scene's task over the real
UDP stream, seen through the telemetry, starting by itself once a scene is ready and then holding still."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from ui_helpers import app_config, wait_engaged, wait_until

from vrimit_tui.cli.commands.app import SYNTHETIC_PATHS as CLI_SYNTHETIC_PATHS
from vrimit_tui.engine.engine import EngineConfig
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.synthetic import Waypoint, WaypointPath
from vrimit_tui.operators.plan import TcpPlan
from vrimit_tui.operators.synthetic import BowedPath, Habits, reach_waypoints
from vrimit_tui.robot.model import HOME_TCP_POS_M
from vrimit_tui.session.config import SYNTHETIC_PATHS, SessionConfig, SyntheticConfig
from vrimit_tui.session.session import TeleopSession
from vrimit_tui.store.store import DemoStore
from vrimit_tui.ui import make_app
from vrimit_tui.ui.keys import press_keys
from vrimit_tui.ui.modals import SaveDialog
from vrimit_tui.waiting import wait_for

GOAL = np.array([0.38, -0.10, 0.12])


def _habits(**kw) -> Habits:
    base = Habits(reaction_s=0.5, bow_m=0.02, overshoot_m=0.01, correction_s=0.4, grasp_pause_s=0.3,
                  miss=False, tempo=1.0)
    return replace(base, **kw)


def _distances(plan: TcpPlan, goal: np.ndarray) -> np.ndarray:
    times = np.linspace(0.0, plan.duration_s, 400)
    return np.array([np.linalg.norm(plan.sample(t)[0] - goal) for t in times])


def test_a_reach_waits_a_reaction_time_overshoots_and_corrects_onto_the_target() -> None:
    waypoints, bow = reach_waypoints(GOAL, _habits(), np.random.default_rng(0))
    plan = TcpPlan(HOME_TCP_POS_M, waypoints)
    assert np.allclose(plan.sample(0.45)[0], HOME_TCP_POS_M)  # still during the reaction time
    overshoot_end = plan.start_of(2)
    past = np.linalg.norm(plan.sample(overshoot_end)[0] - HOME_TCP_POS_M)
    assert past > np.linalg.norm(GOAL - HOME_TCP_POS_M) + 0.005  # it went past the target …
    assert np.linalg.norm(plan.sample(plan.duration_s)[0] - GOAL) < 0.008  # … and came back onto it
    approach = GOAL - HOME_TCP_POS_M
    cosine = np.dot(bow, approach) / (np.linalg.norm(bow) * np.linalg.norm(approach))
    assert 0.012 <= np.linalg.norm(bow) <= 0.03 and abs(cosine) < 0.05  # sideways to the approach


def test_a_missed_reach_stays_off_the_target_all_the_way() -> None:
    waypoints, _bow = reach_waypoints(GOAL, _habits(miss=True), np.random.default_rng(1))
    assert _distances(TcpPlan(HOME_TCP_POS_M, waypoints), GOAL)[-50:].min() > 0.03


def test_the_bow_curves_the_approach_and_leaves_its_ends_where_they_were() -> None:
    path = WaypointPath([Waypoint((0.0, 1.0, -0.4), 0.0, 0.0, 0.5), Waypoint((0.2, 1.0, -0.6), 0.0, 1.0, 0.5)],
                        (0.0, 1.0, -0.4))
    bow = np.array([0.0, 0.02, 0.0])
    bowed = BowedPath(path, {1: bow})
    assert bowed.duration_s == path.duration_s
    for t in (0.0, 0.5, 1.5, 2.0):
        assert np.allclose(bowed.sample(t)[0], path.sample(t)[0])
    assert np.allclose(bowed.sample(1.0)[0] - path.sample(1.0)[0], bow)


def test_habits_vary_per_scene_and_some_scenes_are_missed() -> None:
    habits = [Habits.sample(np.random.default_rng([0, seed, 0x5E7])) for seed in range(200)]
    assert len({h.reaction_s for h in habits}) == 200
    assert 0.03 <= np.mean([h.miss for h in habits]) <= 0.2


def test_the_cli_and_the_session_offer_the_same_synthetic_hands() -> None:
    assert CLI_SYNTHETIC_PATHS == SYNTHETIC_PATHS and SYNTHETIC_PATHS[0] == "task"
    assert SyntheticConfig().path == "task"
    with pytest.raises(ConfigError, match="takes no vrimit send options"):
        SyntheticConfig(extra_args=("--dropout-prob", "0.1"))


def _episodes(path: Path) -> list:
    if not path.exists():
        return []
    with DemoStore.open(path) as store:
        return store.episodes()


def test_it_demonstrates_each_scene_after_a_save_a_discard_and_a_next_scene(tmp_path: Path) -> None:
    """Through the session as the app drives it: nothing is recorded without ``r``; each new scene (start,
    save, discard, next) is demonstrated by itself, the arm holding still at the end."""
    from vrimit_tui.hand.receiver import ReceiverConfig

    store = tmp_path / "demos.zarr"
    config = SessionConfig(engine=EngineConfig(receiver=ReceiverConfig(port=0)), task="reach", store=store,
                           synthetic=SyntheticConfig(), first_seed=0)
    session = TeleopSession(config)
    session.start(timeout_s=90)
    operator = session.source
    try:
        def demonstrated() -> bool:
            return operator.finished

        wait_for(lambda: operator.phase == "waiting for r", 30, "the operator to wait for a recording")
        t0 = session.snapshot().tcp_pos_m.copy()
        time.sleep(1.0)
        assert operator.phase == "waiting for r" and np.linalg.norm(session.snapshot().tcp_pos_m - t0) < 0.01
        assert not _episodes(store) and not session.snapshot().has_episode  # it never records by itself
        session.toggle_recording()
        wait_for(demonstrated, 30, "the first scene demonstrated once recording")
        session.toggle_recording()
        t = session.snapshot()
        assert np.linalg.norm(t.tcp_pos_m - t.goal_pos_m) < 0.02 and t.engaged
        held = t.tcp_pos_m.copy()
        time.sleep(0.5)
        assert np.linalg.norm(session.snapshot().tcp_pos_m - held) < 0.01  # holding still

        session.discard()
        wait_for(lambda: operator.phase == "waiting for r", 10, "the discarded scene ready again")
        session.new_episode()  # n
        for _ in range(2):  # record and save two demos: r, a wait, s, as with a person in the headset
            wait_for(lambda: operator.phase == "waiting for r", 10, "the operator ready for the recording")
            session.toggle_recording()
            wait_for(demonstrated, 30, "the scene demonstrated")
            session.save("auto")
            assert not operator.finished  # the next scene has been handed to it

        wait_for(lambda: operator.phase == "waiting for r", 10, "the operator ready for the recording")
        session.toggle_recording()
        wait_for(lambda: session.snapshot().pair_count >= 3, 20, "a few pairs")
        session.toggle_recording()
        session.discard()
        wait_for(lambda: operator.phase == "waiting for r", 10, "the discarded scene ready again")
        session.toggle_recording()
        wait_for(demonstrated, 30, "the discarded scene demonstrated")
        t = session.snapshot()
        assert t.episode_seed == 3 and np.linalg.norm(t.tcp_pos_m - t.goal_pos_m) < 0.02
        assert operator.episodes >= 4 and operator.check() is None
        session.discard()
    finally:
        session.stop()
    infos = _episodes(store)
    assert [(i.seed, i.success, i.label, i.source) for i in infos] == [
        (1, True, "auto", "synthetic"), (2, True, "auto", "synthetic")]


async def test_in_the_app_r_a_wait_and_s_record_one_successful_demo(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    app = make_app(app_config(store, path="task", first_seed=0))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.session.source.finished, 30, "the synthetic operator's reach")
        await press_keys(pilot, "s")
        await wait_until(pilot, lambda: isinstance(app.screen, SaveDialog), 5, "the label prompt")
        await press_keys(pilot, "enter")
        await wait_until(pilot, lambda: _episodes(store), 20, "the saved episode")
    [info] = _episodes(store)
    assert info.success is True and info.seed == 0 and info.n_pairs >= 32


async def test_a_finite_path_says_when_it_has_finished(tmp_path: Path) -> None:
    app = make_app(app_config(tmp_path / "demos.zarr", path="reach"))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await wait_until(pilot, lambda: any("'reach' path has finished" in str(n.message)
                                            for n in app.notices), 30, "the notice that the path ended")
