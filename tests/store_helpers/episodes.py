"""Deterministic synthetic episodes: the content is a function of the seed, so a test can verify
any episode it finds in a store (even one a killed process wrote) against its seed."""

from __future__ import annotations

import itertools

import numpy as np

from vrimit_tui.store.episode import Episode

STATE_NAMES = ("q1", "q2", "q3", "q4", "q5", "q6", "target_x", "target_y", "target_z")
ACTION_NAMES = ("q1_next", "q2_next", "q3_next", "q4_next", "q5_next", "q6_next", "gripper")
ARRAY_FIELDS = (
    "state", "action", "t_s", "lost", "traj_t_ns", "traj_q_rad", "traj_q_cmd_rad", "traj_gripper_cmd", "traj_lost",
    "raw_bytes", "raw_ends", "raw_t_recv_ns",
)
META_FIELDS = ("task", "state_names", "action_names", "operator", "source", "success", "label", "seed",
               "demo_rate_hz", "created_unix_s", "status")


def make_episode(seed: int, *, n_pairs: int = 12, ticks_per_pair: int = 20, n_packets: int = 15,
                 task: str = "reach", traj: bool = True, raw: bool = True) -> Episode:
    """A plausible episode: smooth joint motion at 200 Hz ticks, 10 Hz pairs, JSON-ish datagrams."""
    rng = np.random.default_rng(seed)
    n_ticks = (n_pairs + 1) * ticks_per_pair
    t0_ns = 1_700_000_000_000_000_000 + seed * 1_000_000_000
    t_ns = t0_ns + np.arange(n_ticks, dtype=np.int64) * 5_000_000
    t_s = (t_ns - t0_ns) * 1e-9
    phase = rng.uniform(0, 2 * np.pi, 6)
    q = 0.5 * np.sin(0.8 * t_s[:, None] + phase)
    q_cmd = 0.5 * np.sin(0.8 * (t_s[:, None] + 0.02) + phase)
    grip = np.clip(0.5 + 0.5 * np.sin(t_s + seed), 0, 1)
    lost_ticks = np.zeros(n_ticks, bool)
    lost_ticks[ticks_per_pair * 3: ticks_per_pair * 4 + 5] = seed % 2 == 0
    sample = np.arange(n_pairs + 1) * ticks_per_pair
    state = np.concatenate([q[sample[:-1]], np.tile(rng.uniform(-0.5, 0.5, 3), (n_pairs, 1))], axis=1)
    action = np.concatenate([q_cmd[sample[1:]], grip[sample[1:], None]], axis=1)
    lost = np.array([lost_ticks[a: b + 1].any() for a, b in itertools.pairwise(sample)])
    packets = [f'{{"v":1,"seq":{i},"seed":{seed},"x":{rng.normal():.6f}}}'.encode() for i in range(n_packets)]
    raw_bytes = np.frombuffer(b"".join(packets), np.uint8) if raw else np.zeros(0, np.uint8)
    raw_ends = np.cumsum([len(p) for p in packets]).astype(np.int64) if raw else np.zeros(0, np.int64)
    raw_t = t0_ns + np.sort(rng.integers(0, n_ticks * 5_000_000, n_packets)).astype(np.int64)
    return Episode(
        task=task, state_names=STATE_NAMES, action_names=ACTION_NAMES,
        state=state.astype(np.float32), action=action.astype(np.float32), t_s=t_s[sample[:-1]], lost=lost,
        traj_t_ns=t_ns if traj else np.zeros(0, np.int64),
        traj_q_rad=q.astype(np.float32) if traj else None,
        traj_q_cmd_rad=q_cmd.astype(np.float32) if traj else None,
        traj_gripper_cmd=grip.astype(np.float32) if traj else np.zeros(0, np.float32),
        traj_lost=lost_ticks if traj else np.zeros(0, bool),
        raw_bytes=raw_bytes, raw_ends=raw_ends, raw_t_recv_ns=raw_t if raw else np.zeros(0, np.int64),
        operator=f"op{seed % 3}", source="operator", success=bool(seed % 3), label=f"seed{seed}", seed=seed,
        demo_rate_hz=10.0, created_unix_s=1_700_000_000.0 + seed,
    )


def same_data(a: Episode, b: Episode) -> list[str]:
    """Names of the array fields on which two episodes differ (empty = identical data)."""
    bad = []
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        x = np.zeros((0, 6)) if x is None else np.asarray(x)
        y = np.zeros((0, 6)) if y is None else np.asarray(y)
        if x.size == 0 and y.size == 0:
            continue
        if x.shape != y.shape or not np.array_equal(x.astype(y.dtype), y):
            bad.append(name)
    return bad
