"""More training episodes from the demos, by the task's structure: hindsight goals and the base-yaw symmetry.

- **Hindsight** (``hindsight = K``): a reach demo passes through many TCP points, and its prefix up
  to one of them, followed by a hold there, is a demo of reaching that point: K such episodes per
  demo, their ``target_*`` set to a TCP point the demo reached (at least ``HINDSIGHT_MIN_TRAVEL_M``
  from where it started). A pick-and-place demo is a demo of placing the cube where it actually
  came to rest: one more episode with ``target_*`` set to the cube's final position (when the cube
  ended released and on the table).
- **Yaw** (``yaw_copies = K``): joint 1 turns the whole arm about the base z axis, so turning a
  demo's q1 (state and action) by θ and every point (``target_*``, ``cube_*``) by θ about that
  axis is again a demo the kinematics can execute; gravity and the table do not change. K copies per
  demo, θ uniform in ±``yaw_range_rad``, kept only where q1 stays within its joint limits. Checked
  against the chain's forward kinematics before use (a robot whose first joint is not a base yaw
  is refused).

Which fields are which comes from their names (``qK``, ``qK_next``, ``P_x/y/z``), as for the TCP
features. The new episodes follow the demos in the training pairs, each with an episode index of
its own, so action chunks are cut within them.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vrimit_tui.errors import ConfigError

Fk = Callable[[np.ndarray], np.ndarray]
"""Forward kinematics: TCP positions ``(N, 3)`` [m] of joint angles ``(N, n_joints)`` (q1 first)."""

HINDSIGHT_MIN_TRAVEL_M = 0.08
"""A hindsight goal lies at least this far from the TCP's start (the reach task starts no closer) [m]."""
HINDSIGHT_HOLD_PAIRS = 5
"""Pairs of holding still at the hindsight goal that end a relabelled prefix (0.5 s at 10 Hz)."""
PLACE_REST_TOLERANCE_M = 0.005
"""A pick-and-place demo relabels to its cube's final position only if the cube ended within this
height of where it started (resting on the table, not in the hand) [m]."""
GOAL = "target"
CUBE = "cube"
_AXES = ("_x", "_y", "_z")


@dataclass(frozen=True)
class Layout:
    """The columns of the joints, the goal, the cube and the gripper, in a state and an action."""

    joints: tuple[int, ...]
    """State columns of q1..qn."""
    goal: tuple[int, int, int] | None
    cube: tuple[int, int, int] | None
    gripper_state: int | None
    next_joints: tuple[int, ...]
    """Action columns of q1_next..qn_next."""
    points: tuple[tuple[int, int, int], ...]
    """Every point of the state (goal, cube, …), as its x, y, z columns."""

    @classmethod
    def of(cls, state_names: tuple[str, ...], action_names: tuple[str, ...]) -> Layout:
        """Find the fields by name; ConfigError when the joints are not in the state and the action."""
        n_joints = sum(bool(re.fullmatch(r"q\d+", name)) for name in state_names)
        s = {name: k for k, name in enumerate(state_names)}
        a = {name: k for k, name in enumerate(action_names)}
        missing = [f"q{k + 1}" for k in range(n_joints) if f"q{k + 1}" not in s or f"q{k + 1}_next" not in a]
        if missing or not n_joints:
            raise ConfigError(f"relabelling needs the joints q1..q{n_joints} in the state and q1_next.. in the "
                              f"action; {', '.join(missing)} missing")

        def point(stem: str) -> tuple[int, int, int] | None:
            cols = [s.get(stem + axis) for axis in _AXES]
            return tuple(cols) if all(c is not None for c in cols) else None

        stems = [name[:-2] for name in state_names if name.endswith("_x")]
        points = tuple(p for p in (point(stem) for stem in stems) if p is not None)
        return cls(tuple(s[f"q{k + 1}"] for k in range(n_joints)), point(GOAL), point(CUBE),
                   s.get("gripper_open"), tuple(a[f"q{k + 1}_next"] for k in range(n_joints)), points)


def _episodes(episode_index: np.ndarray) -> list[np.ndarray]:
    ep = np.asarray(episode_index)
    if ep.ndim != 1 or np.any(np.diff(ep) < 0):
        raise ConfigError("episode_index must give each pair's episode, episodes one after another")
    return [np.flatnonzero(ep == e) for e in np.unique(ep)]


def hindsight_reach(states: np.ndarray, actions: np.ndarray, rows: np.ndarray, layout: Layout, fk: Fk, k: int,
                    rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to ``k`` episodes from one reach demo (its ``rows``): the prefix up to a TCP point it reached, with
    that point as the target, then ``HINDSIGHT_HOLD_PAIRS`` pairs holding still there."""
    s, a = states[rows], actions[rows]
    tcp = fk(s[:, list(layout.joints)])
    far = np.flatnonzero(np.linalg.norm(tcp - tcp[0], axis=1) >= HINDSIGHT_MIN_TRAVEL_M)
    far = far[far >= 1]
    if far.size == 0:
        return []
    out = []
    for j in rng.choice(far, size=min(k, far.size), replace=False):
        hold_s = np.repeat(s[j : j + 1], HINDSIGHT_HOLD_PAIRS, axis=0)
        hold_a = np.repeat(a[j : j + 1], HINDSIGHT_HOLD_PAIRS, axis=0)
        hold_a[:, list(layout.next_joints)] = s[j, list(layout.joints)]
        ep_s, ep_a = np.vstack([s[:j], hold_s]), np.vstack([a[:j], hold_a])
        ep_s[:, list(layout.goal)] = tcp[j]
        out.append((ep_s, ep_a))
    return out


def hindsight_place(states: np.ndarray, actions: np.ndarray, rows: np.ndarray,
                    layout: Layout) -> list[tuple[np.ndarray, np.ndarray]]:
    """The pick-and-place demo ``rows`` with the cube's final resting position as its place, if it ended
    released (gripper open) and on the table (as high as it started); else nothing."""
    s, a = states[rows].copy(), actions[rows]
    cube = list(layout.cube)
    start, end = s[0, cube], s[-1, cube]
    released = layout.gripper_state is None or s[-1, layout.gripper_state] > 0.5
    if not released or abs(end[2] - start[2]) > PLACE_REST_TOLERANCE_M:
        return []
    s[:, list(layout.goal)] = end
    return [(s, a)]


def yaw_rotate(states: np.ndarray, actions: np.ndarray, layout: Layout, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """One episode turned by ``theta`` about the base z axis: q1 (state and action) + θ, every point rotated."""
    s, a = states.copy(), actions.copy()
    s[:, layout.joints[0]] += theta
    a[:, layout.next_joints[0]] += theta
    c, si = np.cos(theta), np.sin(theta)
    for x, y, _ in layout.points:
        px, py = states[:, x], states[:, y]
        s[:, x], s[:, y] = c * px - si * py, si * px + c * py
    return s, a


def check_yaw_symmetry(fk: Fk, n_joints: int, tolerance_m: float = 1e-6) -> None:
    """ConfigError unless turning q1 by θ turns the TCP by θ about the base z axis (a base-yaw first joint)."""
    q = np.linspace(-0.6, 0.9, n_joints)[None, :]
    turned = q.copy()
    turned[:, 0] += 0.7
    p, p_turned = fk(q)[0], fk(turned)[0]
    c, s = np.cos(0.7), np.sin(0.7)
    expected = np.array([c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]])
    if np.linalg.norm(p_turned - expected) > tolerance_m:
        raise ConfigError("yaw copies need a first joint that turns the arm about the base z axis; "
                          "this robot's does not")


@dataclass(frozen=True)
class Expansion:
    """The training pairs after relabelling: the demos' first, then the new episodes."""

    states: np.ndarray
    actions: np.ndarray
    episode_index: np.ndarray
    added: dict[str, int]
    """Episodes added, by kind (``hindsight``, ``yaw``)."""


def expand(states: np.ndarray, actions: np.ndarray, episode_index: np.ndarray, state_names: tuple[str, ...],
           action_names: tuple[str, ...], fk: Fk, *, hindsight: int = 0, yaw_copies: int = 0,
           yaw_range_rad: float = 0.7, q1_limits: tuple[float, float] = (-np.inf, np.inf),
           seed: int = 0) -> Expansion:
    """The demos plus ``hindsight`` relabelled and ``yaw_copies`` turned episodes per demo (see the module).

    Yaw copies are made of the demos and of their hindsight episodes alike. Deterministic in ``seed``.
    """
    layout = Layout.of(tuple(state_names), tuple(action_names))
    states, actions = np.asarray(states, dtype=np.float64), np.asarray(actions, dtype=np.float64)
    rng = np.random.default_rng(seed)
    episodes = [(states[r], actions[r]) for r in _episodes(episode_index)]
    added = {"hindsight": 0, "yaw": 0}
    if hindsight > 0:
        if layout.goal is None:
            raise ConfigError("hindsight relabelling needs a goal (target_x/y/z) in the state")
        new = []
        for rows in _episodes(episode_index):
            if layout.cube is not None:
                new += hindsight_place(states, actions, rows, layout)
            else:
                new += hindsight_reach(states, actions, rows, layout, fk, hindsight, rng)
        added["hindsight"] = len(new)
        episodes += new
    if yaw_copies > 0:
        check_yaw_symmetry(fk, len(layout.joints))
        lo, hi = q1_limits
        new = []
        for s, a in episodes:
            for theta in rng.uniform(-yaw_range_rad, yaw_range_rad, size=yaw_copies):
                turned = yaw_rotate(s, a, layout, float(theta))
                q1 = np.concatenate([turned[0][:, layout.joints[0]], turned[1][:, layout.next_joints[0]]])
                if q1.min() >= lo and q1.max() <= hi:
                    new.append(turned)
        added["yaw"] = len(new)
        episodes += new
    index = np.concatenate([np.full(len(s), i, dtype=np.int64) for i, (s, _) in enumerate(episodes)])
    return Expansion(np.vstack([s for s, _ in episodes]), np.vstack([a for _, a in episodes]), index, added)
