"""A scripted operator's hand for scenarios: the task-aware hand of ``vrimit collect``, streamed over a real
socket to the app's engine, that sees the scene only as an operator does — through the engine's telemetry.

It rests until told to ``play`` an episode's scene, follows the plan a skilled person would, looks
once at the cube in the grip (from the published cube and TCP positions) and aims the place, then
rests again. ``mute`` silences it for a while, as a tracker that loses the hand.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.hand.noise import NoiseConfig
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.operators.scripted import OperatorConfig, OperatorStream, ScriptedOperator
from vrimit_tui.tasks.base import Task
from vrimit_tui.tasks.registry import make_task

HELD_DISTANCE_M = 0.03
"""The operator takes the cube for held when its centre is this close to the TCP with the gripper closing."""


def scene_of(task: Task, seed: int) -> None:
    """Set ``task``'s scene to episode ``seed`` as ``reset`` would, without a simulator (for planning)."""
    if task.name == "reach":
        task.target_pos_m = task.sample_target(seed)
    else:
        task.cube_start_m, task.cube_start_yaw_rad = task.sample_start(seed)


class OperatorHand:
    """Streams the scripted operator of ``task`` to ``target`` in ``fmt`` (see the module docstring)."""

    def __init__(self, task: str, target: tuple[str, int], fmt: str = "binary", rate_hz: float = 90.0,
                 noise_mm: float = 1.0, transport: str = "udp", seed: int = 0) -> None:
        self.task = make_task(task)
        base = OperatorConfig()
        noise = replace(base.noise, white_std_m=noise_mm / 1000.0) if noise_mm > 0 else NoiseConfig()
        self.config = replace(base, fmt=fmt, rate_hz=rate_hz, noise=noise)
        self.scripted = ScriptedOperator(self.task, self.config)
        self.stream = OperatorStream(self.config.rest_pos_m, self.config.hand)
        self.sender = HandSender(SenderConfig(target=target, transport=transport, fmt=fmt, rate_hz=rate_hz,
                                              hand=self.config.hand, noise=noise, seed=seed), path=self.stream)
        self._watcher: threading.Thread | None = None
        self._stop = threading.Event()

    def start(self) -> None:
        self.sender.start()

    def play(self, seed: int, telemetry: Callable[[], Telemetry | None]) -> None:
        """Play the episode of scene ``seed`` from the rest pose; ``telemetry`` is how the operator sees."""
        scene_of(self.task, seed)
        plan = self.scripted.tcp_plan(seed)
        self.stream.play(self.scripted.hand_path(plan))
        look_at_s = self.scripted.look_time_s(plan)
        if look_at_s is not None:
            self._watcher = threading.Thread(target=self._look, args=(plan, look_at_s, telemetry), daemon=True,
                                             name="scenario-operator-look")
            self._watcher.start()

    def _look(self, plan, look_at_s: float, telemetry: Callable[[], Telemetry | None]) -> None:
        while not self._stop.is_set() and self.stream.elapsed_s < look_at_s and not self.stream.finished:
            self._stop.wait(0.01)
        t = telemetry()
        if self._stop.is_set() or t is None or self.stream.finished:
            return
        held = (float(np.linalg.norm(t.object_pos_m - t.tcp_pos_m)) < HELD_DISTANCE_M and t.gripper_open < 0.9)
        self.stream.swap(self.scripted.hand_path(self.scripted.look_at(plan, t.object_pos_m, t.tcp_pos_m, held)))

    @property
    def finished(self) -> bool:
        """The episode being played has been played out (or none was played)."""
        return self.stream.finished

    def return_to_rest(self) -> None:
        self.stream.return_to_rest()

    def mute(self, seconds: float) -> None:
        self.sender.mute(seconds)

    def stop(self) -> None:
        self._stop.set()
        self.sender.close()
