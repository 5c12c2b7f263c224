"""A terminal plot of an episode's joint trajectories, for ``vrimit demos show``.

Uses plotext: on a terminal braille markers, one colour per joint; without one (a pipe, a log)
no colours, and each joint's curve is drawn with its own digit. The legend is a line under the
plot, never inside it, where it would cover the curves' start.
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


JOINT_COLORS: tuple[str, ...] = ("red", "green", "orange", "blue", "magenta", "cyan", "white")
"""plotext colour of joint k (cycled)."""


def plot_joints(ep: Episode, *, width: int = 100, height: int = 22, color: bool = False) -> str:
    """The joint trajectories of ``ep`` as a text plot ``width`` × ``height`` characters, then its legend."""
    import plotext as plt

    t, q, what = joint_curves(ep, max_points=4 * width)
    plt.clear_figure()
    plt.plotsize(width, height)
    plt.theme("pro" if color else "clear")
    legend = []
    for j in range(q.shape[1]):
        name = f"q{j + 1}"
        if color:
            tint = JOINT_COLORS[j % len(JOINT_COLORS)]
            plt.plot(t.tolist(), q[:, j].tolist(), marker="braille", color=tint)
            legend.append(plt.colorize(f"━━ {name}", tint))
        else:
            digit = str((j + 1) % 10)
            plt.plot(t.tolist(), q[:, j].tolist(), marker=digit)
            legend.append(f"{digit} {name}")
    plt.title(f"{ep.id or 'episode'} {ep.task}: {what} [rad]")
    plt.xlabel("t [s]")
    text = plt.build()
    plt.clear_figure()
    if not color:
        text = plt.uncolorize(text)
    return f"{text}\n{' ' * 6}{'   '.join(legend)}"
