"""Closed-loop rollouts: the policy acts once per demo interval, the simulator steps at the control rate.

Each action (next joint targets + gripper) is commanded once and held for one demo interval
(1/10 s = 50 physics steps at 500 Hz), so the policy sees the world at the rate its demos were
recorded. The task's ``on_tick`` runs after every physics step, as in the engine; an episode ends
at success or at the task's time limit. No UDP, no IK: the policy talks to ``Sim`` directly.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.evaluation.policies import Policy
from vrimit_tui.robot.model import HOME_Q_RAD, arm_joint_limits
from vrimit_tui.robot.sim import Sim, SimConfig
from vrimit_tui.tasks.base import Task, sim_config_for
from vrimit_tui.tasks.registry import make_task


@dataclass(frozen=True, slots=True)
class RolloutConfig:
    """How rollouts step the world."""

    demo_rate_hz: float = 10.0
    """Policy rate [Hz]: one action per demo interval, as in the recorded demos."""
    control_rate_hz: float = 500.0
    """Physics rate [Hz] (the engine's control rate)."""
    time_limit_s: float | None = None
    """Episode time limit [s]; None uses the task's."""
    stop_on_success: bool = True
    """End an episode as soon as the task reports success (else run to the time limit)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.demo_rate_hz) and 1.0 <= self.demo_rate_hz <= 100.0):
            raise ConfigError(f"demo rate must be in [1, 100] Hz, got {self.demo_rate_hz}")
        if not (math.isfinite(self.control_rate_hz) and 50.0 <= self.control_rate_hz <= 2000.0):
            raise ConfigError(f"control rate must be in [50, 2000] Hz, got {self.control_rate_hz}")
        if self.control_rate_hz < self.demo_rate_hz:
            raise ConfigError("the control rate must be at least the demo rate")
        if self.time_limit_s is not None and not (math.isfinite(self.time_limit_s) and self.time_limit_s > 0):
            raise ConfigError(f"time limit must be a number of seconds > 0, got {self.time_limit_s}")

    @property
    def steps_per_action(self) -> int:
        return max(1, round(self.control_rate_hz / self.demo_rate_hz))


@dataclass(slots=True)
class EpisodeOutcome:
    """What one rollout did."""

    seed: int
    success: bool
    actions: int
    """Policy actions taken (the episode length in demo pairs)."""
    duration_s: float
    """Simulated time [s]."""
    info: dict[str, Any] = field(default_factory=dict)
    """The task's figures at the end (distances, flags)."""
    error: str | None = None
    """Why the episode was cut short by the policy (an invalid action), if it was."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class RolloutWorld:
    """One simulator with one task in it, reused for many episodes."""

    def __init__(
        self, task: Task | str, config: RolloutConfig | None = None, sim_config: SimConfig | None = None,
    ) -> None:
        self.task = make_task(task) if isinstance(task, str) else task
        self.config = config or RolloutConfig()
        base = sim_config or SimConfig(rate_hz=self.config.control_rate_hz)
        if base.rate_hz != self.config.control_rate_hz:
            raise ConfigError("the simulator's rate must equal the rollout's control rate")
        self.sim = Sim(sim_config_for(self.task, base))
        try:
            self.task.build(self.sim)
        except BaseException:
            self.sim.close()
            raise
        limits = arm_joint_limits()
        self._lo, self._hi = limits.lower_rad, limits.upper_rad
        self.physics_steps = 0
        """Physics steps run so far, over all episodes."""

    def run(self, policy: Policy, seed: int) -> EpisodeOutcome:
        """One closed-loop episode of ``policy`` on the scene of ``seed``."""
        c, task, sim = self.config, self.task, self.sim
        task.reset(sim, seed)
        sim.reset(HOME_Q_RAD, 1.0)
        policy.reset(seed)
        limit_s = c.time_limit_s if c.time_limit_s is not None else task.time_limit_s
        n_actions = max(1, math.ceil(limit_s * c.demo_rate_hz - 1e-9))
        k_steps = c.steps_per_action
        on_tick, step = task.on_tick, sim.step
        success, error, taken = False, None, 0
        for _ in range(n_actions):
            action = np.asarray(policy.act(task.state(sim, sim.q_rad(), sim.gripper_open())), dtype=np.float64)
            if action.shape != (7,) or not np.all(np.isfinite(action)):
                error = f"invalid action {np.round(action, 4).tolist()} (need 7 finite numbers)"
                break
            sim.command(np.clip(action[:6], self._lo, self._hi), min(max(action[6], 0.0), 1.0))
            for _ in range(k_steps):
                step()
                on_tick(sim)
            taken += 1
            if task.success(sim):
                success = True
                if c.stop_on_success:
                    break
        self.physics_steps += taken * k_steps
        return EpisodeOutcome(
            seed=seed, success=success, actions=taken, duration_s=round(taken * k_steps / c.control_rate_hz, 4),
            info=task.info(sim), error=error,
        )

    def close(self) -> None:
        self.sim.close()

    def __enter__(self) -> RolloutWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
