"""A terminal plot of an episode's joint trajectories, for ``vrimit demos show``.

Uses plotext (braille markers, one colour per joint); without a terminal the colours are
stripped so the text stays clean in a pipe or a log.
"""

from __future__ import annotations

import numpy as np

from vrimit_tui.store.episode import Episode


def joint_curves(ep: Episode, max_points: int) -> tuple[np.ndarray, np.ndarray, str]:
    """(t [s], q (n, J) [rad], what) of the measured joint angles, at most ``max_points`` samples.

    Episodes without a full-rate trajectory show their commanded joint targets at the demo rate.
    """
    if ep.n_ticks >= 2 and ep.traj_q_rad is not None:
        t = (ep.traj_t_ns - ep.traj_t_ns[0]).astype(np.float64) * 1e-9
        q, what = np.asarray(ep.traj_q_rad, np.float64), "measured joint angles"
    else:
        t, q, what = np.asarray(ep.t_s, np.float64), np.asarray(ep.action[:, :-1], np.float64), "joint targets"
    if len(t) > max_points:
        pick = np.linspace(0, len(t) - 1, max_points).round().astype(int)
        t, q = t[pick], q[pick]
    return t, q, what


def plot_joints(ep: Episode, *, width: int = 100, height: int = 22, color: bool = False) -> str:
    """The joint trajectories of ``ep`` as a text plot ``width`` × ``height`` characters."""
    import plotext as plt

    t, q, what = joint_curves(ep, max_points=4 * width)
    plt.clear_figure()
    plt.plotsize(width, height)
    plt.theme("pro" if color else "clear")
    for j in range(q.shape[1]):
        plt.plot(t.tolist(), q[:, j].tolist(), label=f"q{j + 1}", marker="braille")
    plt.title(f"{ep.id or 'episode'} {ep.task}: {what} [rad]")
    plt.xlabel("t [s]")
    text = plt.build()
    plt.clear_figure()
    return text if color else plt.uncolorize(text)
