"""Trained networks as the things they stand for: a BC policy state → action and the IBC state restorer.

A ``Mapping`` says how a network's named inputs and outputs relate to its numbers: per-feature
normalisation, and the *delta* parametrisation, where an output such as ``q1_next`` is predicted
as the change from its input ``q1`` (the stored action stays the next joint angles), optional TCP
features, the bounds outputs are clipped to, and action-chunk output names (``q1_next+2``).
``BCPolicy`` is the evaluation module's ``Policy`` (``act(state) -> action``, ``reset(seed)``);
``load_checkpoint_policy`` is what ``vrimit eval --policy CKPT`` calls.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.kinematics import TcpFeatures
from vrimit_tui.learning.models import MLPConfig, Normalizer, StackedMLP, bounded_log_std

PARAMETRISATIONS: tuple[str, ...] = ("delta", "absolute")
"""``delta``: outputs with a paired input are predicted relative to it; ``absolute``: as they are."""
INPUT_MIN_STD = 1e-2
"""Std floor of an input feature in its own units (rad, m, [0, 1]); a constant feature stays O(1)."""
OUTPUT_MIN_STD = 1e-4
"""Std floor of a target feature (a constant gripper command must not blow up its scale)."""
NEXT_SUFFIX = "_next"
GRIPPER_ACTION = "gripper"
"""The action field of the gripper opening in [0, 1]."""
GRIPPER_MODES: tuple[str, ...] = ("mean", "sample")
"""``mean``: command the regressed opening; ``sample``: draw open/closed from it (``BCPolicy``)."""
GRIPPER_CERTAIN = 0.05
"""With ``sample``, a probability within this of 0 or 1 is taken as certain (no draw)."""
CHUNK_SEP = "+"
"""Output ``q1_next+2`` is ``q1_next`` two demo steps later (an action chunk)."""


def chunk_names(names: tuple[str, ...], k: int) -> tuple[str, ...]:
    """The output names of a ``k``-action chunk: ``names``, then ``name+1`` … ``name+(k-1)``."""
    return tuple(names) + tuple(f"{n}{CHUNK_SEP}{j}" for j in range(1, k) for n in names)


def base_names(names: tuple[str, ...]) -> tuple[str, ...]:
    """The action names of a chunk's first step (inverse of ``chunk_names``)."""
    return tuple(n for n in names if CHUNK_SEP not in n)


def residual_pairs(in_names: tuple[str, ...], out_names: tuple[str, ...]) -> tuple[int, ...]:
    """For each output, the input column it is the next (or previous) value of, else −1.

    ``q1_next`` pairs with ``q1`` (BC: state → action) and ``q1`` with ``q1_next`` (IBC: action → state).
    """
    index = {name: k for k, name in enumerate(in_names)}
    pairs = []
    for name in out_names:
        name = name.split(CHUNK_SEP)[0]
        partner = name.removesuffix(NEXT_SUFFIX) if name.endswith(NEXT_SUFFIX) else name + NEXT_SUFFIX
        pairs.append(index.get(partner, -1))
    return tuple(pairs)


@dataclass(frozen=True)
class Mapping:
    """How a network maps named physical inputs to named physical outputs."""

    in_names: tuple[str, ...]
    out_names: tuple[str, ...]
    parametrisation: str
    residual: tuple[int, ...]
    """Per output, the input column it is predicted relative to (−1: absolute)."""
    in_norm: Normalizer
    """Normalisation of the network inputs: the named inputs, then the features."""
    out_norm: Normalizer
    """Normalisation of the targets as the network sees them (residuals where ``residual`` ≥ 0)."""
    out_lo: np.ndarray
    """Lower bound of each output [its units]; −inf where unbounded."""
    out_hi: np.ndarray
    features: TcpFeatures | None = None
    """TCP (and IK) features appended to the inputs (``kinematics``), or None."""

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray, in_names: tuple[str, ...], out_names: tuple[str, ...],
            parametrisation: str, out_lo: np.ndarray, out_hi: np.ndarray,
            features: TcpFeatures | None = None) -> Mapping:
        """Fit the normalisation of inputs ``x`` and targets ``y`` under the given parametrisation."""
        if parametrisation not in PARAMETRISATIONS:
            raise ConfigError(f"parametrisation must be one of {', '.join(PARAMETRISATIONS)}, got {parametrisation!r}")
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if x.shape[1:] != (len(in_names),) or y.shape[1:] != (len(out_names),) or x.shape[0] != y.shape[0]:
            raise ConfigError(f"data of shapes {x.shape} → {y.shape} does not fit {len(in_names)} input "
                              f"and {len(out_names)} output names")
        residual = residual_pairs(in_names, out_names) if parametrisation == "delta" else (-1,) * len(out_names)
        n_in = len(in_names) + (len(features.names) if features else 0)
        unit_in = Normalizer(np.zeros(n_in), np.ones(n_in))
        unit_out = Normalizer(np.zeros(y.shape[1]), np.ones(y.shape[1]))
        lo, hi = np.asarray(out_lo, dtype=np.float64), np.asarray(out_hi, dtype=np.float64)
        raw = cls(tuple(in_names), tuple(out_names), parametrisation, residual, unit_in, unit_out, lo, hi, features)
        return replace(raw, in_norm=Normalizer.fit(raw.encode_inputs(x).astype(np.float64), INPUT_MIN_STD),
                       out_norm=Normalizer.fit(raw._residualise(x, y), OUTPUT_MIN_STD))

    @property
    def in_dim(self) -> int:
        """Width of the network input: the named inputs and the features."""
        return len(self.in_names) + (len(self.features.names) if self.features else 0)

    @property
    def _mask(self) -> np.ndarray:
        return np.asarray(self.residual) >= 0

    def _residualise(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        out = np.array(y, dtype=np.float64)
        mask = self._mask
        out[:, mask] -= x[:, np.asarray(self.residual)[mask]]
        return out

    def input_encoder(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """A function from physical inputs ``(..., in)`` to normalised network inputs, float32 tensors."""
        mean = torch.from_numpy(self.in_norm.mean.astype(np.float32))
        inv_std = torch.from_numpy((1.0 / self.in_norm.std).astype(np.float32))
        features = self.features

        def encode(x: torch.Tensor) -> torch.Tensor:
            x = x.to(torch.float32)
            if features is not None:
                x = torch.cat([x, features(x)], dim=-1)
            return (x - mean) * inv_std

        return encode

    def encode_inputs(self, x: np.ndarray) -> np.ndarray:
        """Normalised network inputs, float32."""
        with torch.no_grad():
            return self.input_encoder()(torch.from_numpy(np.asarray(x, dtype=np.float32))).numpy()

    def encode_targets(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Normalised network targets for inputs ``x`` and outputs ``y``, float32."""
        raw = self._residualise(np.asarray(x, dtype=np.float64), y)
        return ((raw - self.out_norm.mean) / self.out_norm.std).astype(np.float32)

    def decode(self, x: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Physical outputs (within the bounds) from inputs ``x`` ``(N, in)`` and network outputs ``(..., N, out)``."""
        y = np.asarray(t, dtype=np.float64) * self.out_norm.std + self.out_norm.mean
        mask = self._mask
        y[..., mask] += np.asarray(x, dtype=np.float64)[:, np.asarray(self.residual)[mask]]
        return np.clip(y, self.out_lo, self.out_hi)

    def noise_transfer(self) -> np.ndarray:
        """``(in, out)``: how a physical perturbation of the named inputs shifts the normalised targets.

        Moving a paired input (``q1``) by δ while its absolute target (``q1_next``) stays moves the
        residual target by −δ: noise on the inputs then teaches the way back onto the demo.
        """
        m = np.zeros((len(self.in_names), len(self.out_names)))
        for o, i in enumerate(self.residual):
            if i >= 0:
                m[i, o] = -1.0 / self.out_norm.std[o]
        return m

    def to_dict(self) -> dict:
        """Checkpoint-ready form."""
        return {
            "in_names": list(self.in_names), "out_names": list(self.out_names),
            "parametrisation": self.parametrisation, "residual": list(self.residual),
            "in_norm": self.in_norm.to_dict(), "out_norm": self.out_norm.to_dict(),
            "out_lo": self.out_lo.tolist(), "out_hi": self.out_hi.tolist(),
            "features": self.features.to_dict() if self.features else None,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Mapping:
        """Inverse of ``to_dict``."""
        return cls(
            tuple(d["in_names"]), tuple(d["out_names"]), str(d["parametrisation"]),
            tuple(int(v) for v in d["residual"]),
            Normalizer.from_dict(d["in_norm"]), Normalizer.from_dict(d["out_norm"]),
            np.asarray(d["out_lo"], dtype=np.float64), np.asarray(d["out_hi"], dtype=np.float64),
            TcpFeatures.from_dict(d["features"]) if d.get("features") else None,
        )


def _network_record(net: StackedMLP, mapping: Mapping) -> dict:
    return {
        "in_dim": net.in_dim, "out_dim": net.out_dim,
        "hidden": list(net.config.hidden), "members": net.config.members,
        "params": net.flat.detach().clone(), "mapping": mapping.to_dict(),
    }


def load_params(net: StackedMLP, params: object) -> None:
    """Copy a checkpoint's weights into ``net``; CheckpointError when they do not fit its shape."""
    from vrimit_tui.learning.errors import CheckpointError

    if not isinstance(params, torch.Tensor) or params.shape != net.flat.shape:
        raise CheckpointError("network parameters do not fit the network shape the checkpoint states")
    with torch.no_grad():
        net.flat.copy_(params)


def _network_from_record(record: dict) -> tuple[StackedMLP, Mapping]:
    from vrimit_tui.learning.errors import CheckpointError

    try:
        net = StackedMLP(int(record["in_dim"]), int(record["out_dim"]),
                         MLPConfig(tuple(int(h) for h in record["hidden"]), int(record["members"])))
        mapping = Mapping.from_dict(record["mapping"])
        params = record["params"]
    except (KeyError, TypeError, ValueError, ConfigError) as exc:
        raise CheckpointError(f"the network record is incomplete or damaged ({type(exc).__name__}: {exc})") from None
    load_params(net, params)
    return net, mapping


class BCPolicy:
    """The BC policy π_θ: state → action (the mean over the ensemble's members).

    ``gripper = "sample"``: the network was trained on open/closed gripper labels, so its gripper
    output is the probability that the demo's gripper is open in this state, and ``act`` draws the
    opening from it (certain within ``GRIPPER_CERTAIN`` of 0 or 1). A memoryless policy cannot tell
    the states of "hold the cube a moment longer" from "release it now", which look alike; the
    mean of those labels (say 0.25) commands a gripper that never opens, while a draw opens it
    after a few steps on average, as the demos did.

    A network trained on action chunks predicts the next k actions; ``act`` executes the first
    ``chunk_exec`` of them before it predicts again, which carries it through the demos' pauses
    (a waypoint reached at zero speed is a fixed point for a policy that predicts one step).
    """

    def __init__(self, net: StackedMLP, mapping: Mapping, gripper: str = "mean", chunk_exec: int = 1) -> None:
        if net.in_dim != mapping.in_dim or net.out_dim != len(mapping.out_names):
            raise ConfigError("BC network does not fit its state/action names")
        if gripper not in GRIPPER_MODES:
            raise ConfigError(f"gripper mode must be one of {', '.join(GRIPPER_MODES)}, got {gripper!r}")
        self.net, self.mapping, self.gripper = net, mapping, gripper
        self._actions = base_names(mapping.out_names)
        self.chunk = len(mapping.out_names) // len(self._actions)
        if not 1 <= chunk_exec <= self.chunk:
            raise ConfigError(f"executed chunk steps must be in 1..{self.chunk}, got {chunk_exec}")
        self.chunk_exec = chunk_exec
        self._gripper_col = self._actions.index(GRIPPER_ACTION) if GRIPPER_ACTION in self._actions else -1
        self._rng = np.random.default_rng(0)
        self._queue: list[np.ndarray] = []

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.mapping.in_names

    @property
    def action_names(self) -> tuple[str, ...]:
        return self._actions

    def predict_chunk(self, states: np.ndarray) -> np.ndarray:
        """Action chunks ``(N, chunk, A)`` for states ``(N, S)``, within the action bounds (the gripper
        as a probability of open when ``gripper = "sample"``); deterministic."""
        x = np.atleast_2d(np.asarray(states, dtype=np.float64))
        if x.shape[1] != len(self.mapping.in_names):
            raise ConfigError(f"state has {x.shape[1]} fields, the policy expects {len(self.mapping.in_names)}")
        with torch.no_grad():
            t = self.net(torch.from_numpy(self.mapping.encode_inputs(x))).mean(dim=0)
        return self.mapping.decode(x, t.numpy()).reshape(x.shape[0], self.chunk, len(self._actions))

    def predict(self, states: np.ndarray) -> np.ndarray:
        """The next action ``(N, A)`` for states ``(N, S)`` (a chunk's first); deterministic."""
        return self.predict_chunk(states)[:, 0]

    def act(self, state: np.ndarray) -> np.ndarray:
        """The action for one state (the evaluation ``Policy`` protocol)."""
        if not self._queue:
            self._queue = list(self.predict_chunk(np.asarray(state, dtype=np.float64)[None, :])[0, : self.chunk_exec])
        action = self._queue.pop(0)
        if self.gripper == "sample" and self._gripper_col >= 0:
            p = float(np.clip(action[self._gripper_col], 0.0, 1.0))
            if GRIPPER_CERTAIN < p < 1.0 - GRIPPER_CERTAIN:
                p = float(self._rng.random() < p)
            action[self._gripper_col] = round(p)
        return action

    def reset(self, seed: int | None = None) -> None:
        """A new episode: forget the chunk in progress; the gripper draws restart from ``seed``."""
        self._rng = np.random.default_rng(seed)
        self._queue = []

    def to_record(self) -> dict:
        """Checkpoint-ready form (weights as a tensor, the rest plain data)."""
        return _network_record(self.net, self.mapping) | {"gripper": self.gripper, "chunk_exec": self.chunk_exec}

    @classmethod
    def from_record(cls, record: dict) -> BCPolicy:
        """Inverse of ``to_record``."""
        return cls(*_network_from_record(record), gripper=str(record.get("gripper", "mean")),
                   chunk_exec=int(record.get("chunk_exec", 1)))


class IBCModel:
    """The IBC model f_φ: action → a Gaussian over the state that led to it (a mixture over members)."""

    def __init__(self, net: StackedMLP, mapping: Mapping) -> None:
        if net.in_dim != mapping.in_dim or net.out_dim != 2 * len(mapping.out_names):
            raise ConfigError("IBC network does not fit its action/state names (it outputs mean and log-std)")
        self.net, self.mapping = net, mapping

    def _heads(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = np.atleast_2d(np.asarray(actions, dtype=np.float64))
        if a.shape[1] != len(self.mapping.in_names):
            raise ConfigError(f"action has {a.shape[1]} fields, the IBC model expects {len(self.mapping.in_names)}")
        dim = len(self.mapping.out_names)
        with torch.no_grad():
            out = self.net(torch.from_numpy(self.mapping.encode_inputs(a)))
            log_std, _ = bounded_log_std(out[..., dim:])
        return a, out[..., :dim].numpy().astype(np.float64), np.exp(log_std.numpy().astype(np.float64))

    def mean_std(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Restored state mean and std ``(N, S)`` in physical units (the mixture's, over members)."""
        a, mu, sd = self._heads(actions)
        mean_t = mu.mean(axis=0)
        var_t = (sd**2 + mu**2).mean(axis=0) - mean_t**2
        std = np.sqrt(np.maximum(var_t, 0.0)) * self.mapping.out_norm.std
        return self.mapping.decode(a, mean_t), std

    def sample(self, actions: np.ndarray, k: int, rng: np.random.Generator, std_scale: float = 1.0) -> np.ndarray:
        """``k`` restored states per action ``(N, k, S)``, within the state bounds; ``std_scale`` tempers σ."""
        a, mu, sd = self._heads(actions)
        members, n, dim = mu.shape
        pick = rng.integers(0, members, size=(k, n))
        rows = np.arange(n)[None, :]
        t = mu[pick, rows] + std_scale * sd[pick, rows] * rng.standard_normal((k, n, dim))
        return np.swapaxes(self.mapping.decode(a, t), 0, 1)

    def to_record(self) -> dict:
        """Checkpoint-ready form."""
        return _network_record(self.net, self.mapping)

    @classmethod
    def from_record(cls, record: dict) -> IBCModel:
        """Inverse of ``to_record``."""
        return cls(*_network_from_record(record))


def load_checkpoint_policy(path: str | Path, task: object | None = None) -> BCPolicy:
    """The BC policy of a training checkpoint (``vrimit train``), ready for ``vrimit eval --policy``.

    With ``task`` (anything with ``state_names`` and ``action_names``), the layouts must match the
    checkpoint's, else CheckpointError: a policy never runs on a state it was not trained on.
    """
    from vrimit_tui.learning.checkpoint import load_checkpoint
    from vrimit_tui.learning.errors import CheckpointError

    checkpoint = load_checkpoint(path)
    policy = BCPolicy.from_record(checkpoint.policy_record())
    if task is not None:
        expected = (tuple(getattr(task, "state_names", ())), tuple(getattr(task, "action_names", ())))
        if expected != (policy.state_names, policy.action_names):
            raise CheckpointError(
                f"checkpoint {checkpoint.path} was trained on task {checkpoint.task!r} with state "
                f"{list(policy.state_names)}; task {getattr(task, 'name', '?')!r} has state {list(expected[0])}"
            )
    return policy
