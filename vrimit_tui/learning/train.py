"""Training core: minibatch Adam on a dataset held as one tensor, for BC (MSE) and IBC (Gaussian NLL).

No ``DataLoader``: each epoch draws one permutation (per ensemble member), gathers the dataset in
that order once and slices minibatches off it; the network computes its own gradients
(``models.StackedMLP``) and one fused Adam step updates the flat parameter. ``vrimit bench train``
measures this against a plain ``DataLoader`` loop of the same model.
"""

from __future__ import annotations

import math
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.kinematics import FEATURES, IK_NEAR_M, Chain, TcpFeatures, robot_chain
from vrimit_tui.learning.models import MLPConfig, StackedMLP, gaussian_nll, gaussian_nll_grad_, mse_grad_, mse_loss
from vrimit_tui.learning.policy import (
    CHUNK_SEP,
    GRIPPER_ACTION,
    GRIPPER_MODES,
    PARAMETRISATIONS,
    BCPolicy,
    IBCModel,
    Mapping,
    base_names,
    chunk_names,
    load_params,
)

MODEL_KINDS: tuple[str, ...] = ("bc", "ibc")
STOP_CHECK_EPOCHS = 25
"""Long trainings run in pieces of this many epochs (~0.1 s on 550 pairs), looking at the stop flag
(Ctrl-C) and reporting progress in between."""
_SEED_OFFSET = {"bc": 0, "ibc": 1_000_003}
"""BC and IBC of one seed start from different, but fixed, random streams."""


@dataclass(frozen=True)
class TrainConfig:
    """How one network is trained (the paper: MLP, Adam, lr 1e-3, up to 10^4 epochs)."""

    epochs: int = 10_000
    """Passes over the training pairs."""
    batch_size: int = 64
    """Pairs per Adam step; the last minibatch of an epoch holds the remainder."""
    lr: float = 1e-3
    """Adam learning rate."""
    seed: int = 0
    """Seeds the initial weights, the shuffling and the noise: the same seed, the same run."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths."""
    members: int = 1
    """Ensemble members (predictions are their mean; an IBC sample picks one)."""
    parametrisation: str = "delta"
    """``delta``: joints are predicted as the change from the paired input; ``absolute``: as they are."""
    features: str = "none"
    """``tcp``: the network also sees the TCP position of its joint inputs and every input point
    relative to it (``kinematics``); ``ik``: and the joint steps toward every point from the TCP
    Jacobian; ``none``: the named inputs only (the paper's)."""
    gripper: str = "mean"
    """``sample``: train on open/closed gripper labels (split at 0.5) and let the policy draw the
    opening from the predicted probability (``policy.BCPolicy``); ``mean``: regress the opening."""
    chunk: int = 1
    """BC predicts this many actions ahead from each state (an action chunk); 1 = the paper's next action."""
    chunk_exec: int = 0
    """Actions of a chunk the policy executes before it predicts again (0 = the whole chunk)."""
    state_noise_rad: float = 0.0
    """Std of Gaussian noise on the paired inputs (the current joints) each epoch, with the absolute
    target kept, so the policy learns to steer back onto the demos [rad]; 0 = the paper's plain BC."""
    hindsight: int = 0
    """Hindsight episodes per demo (``relabel``): reach prefixes relabelled to a TCP point they reached,
    pick-and-place demos to where the cube came to rest; 0 = the demos as recorded."""
    yaw_copies: int = 0
    """Copies of every episode turned about the base z axis (joint 1 and every point, ``relabel``); 0 = none."""
    yaw_range_rad: float = 0.7
    """The turn of a yaw copy is uniform in ± this [rad]."""
    threads: int = 1
    """Torch CPU threads; 1 is fastest on a busy 2-core machine (two threads stall when a core is taken)."""

    def __post_init__(self) -> None:
        if not isinstance(self.epochs, int) or not 0 <= self.epochs <= 10_000_000:
            raise ConfigError(f"epochs must be an integer in 0..10^7, got {self.epochs}")
        if not isinstance(self.batch_size, int) or not 1 <= self.batch_size <= 1_000_000:
            raise ConfigError(f"batch size must be an integer in 1..10^6, got {self.batch_size}")
        if not (math.isfinite(self.lr) and 0 < self.lr <= 1):
            raise ConfigError(f"learning rate must be in (0, 1], got {self.lr}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed}")
        if self.parametrisation not in PARAMETRISATIONS:
            raise ConfigError(
                f"parametrisation must be one of {', '.join(PARAMETRISATIONS)}, got {self.parametrisation!r}")
        if self.features not in FEATURES:
            raise ConfigError(f"features must be one of {', '.join(FEATURES)}, got {self.features!r}")
        if self.gripper not in GRIPPER_MODES:
            raise ConfigError(f"gripper mode must be one of {', '.join(GRIPPER_MODES)}, got {self.gripper!r}")
        if not isinstance(self.chunk, int) or not 1 <= self.chunk <= 50:
            raise ConfigError(f"action chunk must be an integer in 1..50, got {self.chunk}")
        if not isinstance(self.chunk_exec, int) or not 0 <= self.chunk_exec <= self.chunk:
            raise ConfigError(f"executed chunk steps must be an integer in 0..{self.chunk}, got {self.chunk_exec}")
        if not (math.isfinite(self.state_noise_rad) and 0 <= self.state_noise_rad <= 1):
            raise ConfigError(f"state noise must be in [0, 1] rad, got {self.state_noise_rad}")
        for name in ("hindsight", "yaw_copies"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 0 <= value <= 100:
                raise ConfigError(f"{name.replace('_', ' ')} must be an integer in 0..100, got {value}")
        if not (math.isfinite(self.yaw_range_rad) and 0 <= self.yaw_range_rad <= math.pi):
            raise ConfigError(f"yaw range must be in [0, pi] rad, got {self.yaw_range_rad}")
        if not isinstance(self.threads, int) or not 1 <= self.threads <= 256:
            raise ConfigError(f"threads must be an integer in 1..256, got {self.threads}")
        object.__setattr__(self, "hidden", MLPConfig(tuple(self.hidden), self.members).hidden)

    @property
    def net(self) -> MLPConfig:
        return MLPConfig(self.hidden, self.members)

    def to_dict(self) -> dict:
        """Checkpoint- and JSON-ready form."""
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """Inverse of ``to_dict``; unknown keys are a ConfigError."""
        known = set(cls.__dataclass_fields__)
        extra = set(d) - known
        if extra:
            raise ConfigError(f"unknown training settings: {', '.join(sorted(extra))}")
        values = dict(d)
        if "hidden" in values:
            values["hidden"] = tuple(values["hidden"])
        return cls(**values)


PRESETS: dict[str, dict] = {
    "paper": {},
    "strong": {"features": "ik", "state_noise_rad": 0.02, "chunk": 5, "chunk_exec": 3, "gripper": "sample",
               "members": 5},
}
"""Named starting points for ``TrainConfig``: ``paper`` is the paper's BC (with the delta
parametrisation); ``strong`` adds TCP and IK features, state noise, action chunks, a sampled gripper
and a 5-member ensemble (see docs/learning.md for what each buys on reach and pick-and-place)."""


def preset_config(name: str, **overrides) -> TrainConfig:
    """The ``TrainConfig`` of preset ``name`` with ``overrides`` applied; ConfigError for an unknown name."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return TrainConfig(**(PRESETS[name] | overrides))


def configure_torch(threads: int) -> None:
    """Set the torch CPU threads for training (process-wide)."""
    torch.set_num_threads(threads)


@contextmanager
def flushed_denormals() -> Iterator[None]:
    """Flush denormal floats to zero while training, and only then (it is a thread-wide FPU mode).

    The Adam moments of dead ReLU units decay through the denormal range, where each elementwise
    op gets several times slower: measured 5–7 against 10–11 ms per epoch on this machine.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


class FlatAdam:
    """Adam (Kingma & Ba; torch's defaults β = (0.9, 0.999), ε = 1e-8) on one flat parameter.

    One fused kernel per step: ``torch.optim.Adam(fused=True)`` calls the same kernel but spends
    about twice its time in Python bookkeeping around it on a 70 k-parameter network (measured
    ~117 µs of ~167 µs per step). Where the kernel is missing, the same update in plain tensor ops.
    """

    def __init__(self, param: torch.Tensor, grad: torch.Tensor, lr: float,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.param, self.grad, self.lr, self.betas, self.eps = param, grad, float(lr), betas, float(eps)
        self.exp_avg = torch.zeros_like(param)
        self.exp_avg_sq = torch.zeros_like(param)
        self.step_count = torch.zeros((), dtype=torch.float32)
        self._fused = getattr(torch, "_fused_adam_", None)

    def step(self) -> None:
        """One update of ``param`` from ``grad``."""
        self.step_count += 1.0
        b1, b2 = self.betas
        if self._fused is not None:
            self._fused([self.param], [self.grad], [self.exp_avg], [self.exp_avg_sq], [], [self.step_count],
                        lr=self.lr, beta1=b1, beta2=b2, weight_decay=0.0, eps=self.eps, amsgrad=False, maximize=False)
            return
        self.step_unfused()

    def step_unfused(self) -> None:
        """The update in plain tensor ops (the fallback, and the reference the tests compare with)."""
        b1, b2 = self.betas
        t = float(self.step_count)
        self.exp_avg.lerp_(self.grad, 1.0 - b1)
        self.exp_avg_sq.mul_(b2).addcmul_(self.grad, self.grad, value=1.0 - b2)
        denom = self.exp_avg_sq.sqrt().div_(math.sqrt(1.0 - b2**t)).add_(self.eps)
        self.param.addcdiv_(self.exp_avg, denom, value=-self.lr / (1.0 - b1**t))

    def state_dict(self) -> dict:
        """Moments and step count (the hyper-parameters live in the training config)."""
        return {"exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(), "step": float(self.step_count)}

    def load_state_dict(self, state: dict) -> None:
        """Inverse of ``state_dict``."""
        for key in ("exp_avg", "exp_avg_sq"):
            value = state[key]
            if not isinstance(value, torch.Tensor) or value.shape != self.param.shape:
                raise ConfigError(f"optimizer state {key} does not fit the network")
            getattr(self, key).copy_(value)
        self.step_count.fill_(float(state["step"]))


@dataclass(frozen=True)
class InputNoise:
    """Gaussian noise on physical inputs each epoch, and what it does to the inputs and targets."""

    raw_inputs: torch.Tensor
    """``(N, S)`` the physical inputs the noise is added to."""
    std: torch.Tensor
    """``(S,)`` noise std per input [its units]; 0 where none."""
    encode: Callable[[torch.Tensor], torch.Tensor]
    """Physical inputs → normalised network inputs (features recomputed on the noisy inputs)."""
    transfer: torch.Tensor
    """``(S, out)`` normalised target shift per unit of input noise."""


@dataclass
class Fitter:
    """Minibatch Adam on one ``StackedMLP`` over normalised inputs and targets held as tensors."""

    net: StackedMLP
    inputs: torch.Tensor
    """``(N, in)`` float32, normalised."""
    targets: torch.Tensor
    """``(N, out)`` float32, normalised (for ``nll`` the state part; the network outputs 2×)."""
    loss: str
    """``mse`` (BC) or ``nll`` (IBC)."""
    batch_size: int
    lr: float
    generator: torch.Generator
    noise: InputNoise | None = None
    """Per-epoch noise on the physical inputs, or None."""
    epoch: int = 0
    optimizer: FlatAdam = field(init=False)

    def __post_init__(self) -> None:
        if self.loss not in ("mse", "nll"):
            raise ConfigError(f"loss must be 'mse' or 'nll', got {self.loss!r}")
        if self.inputs.shape[0] != self.targets.shape[0] or self.inputs.shape[0] < 1:
            raise ConfigError("training needs at least one pair, with as many inputs as targets")
        self.optimizer = FlatAdam(self.net.flat.detach(), self.net.flat.grad, self.lr)
        self._grad = mse_grad_ if self.loss == "mse" else gaussian_nll_grad_
        self._loss = mse_loss if self.loss == "mse" else gaussian_nll

    @property
    def n_pairs(self) -> int:
        return int(self.inputs.shape[0])

    @property
    def steps_per_epoch(self) -> int:
        return -(-self.n_pairs // self.batch_size)

    def _epoch_order(self) -> tuple[torch.Tensor, torch.Tensor]:
        members, n = self.net.config.members, self.n_pairs
        if members == 1:
            perm = torch.randperm(n, generator=self.generator).unsqueeze(0)
        else:
            perm = torch.argsort(torch.rand(members, n, generator=self.generator), dim=1)
        if self.noise is None:
            return self.inputs[perm], self.targets[perm]
        noise = self.noise
        raw = noise.raw_inputs[perm]
        delta = torch.randn(raw.shape, generator=self.generator).mul_(noise.std)
        with torch.no_grad():
            return noise.encode(raw + delta), self.targets[perm] + delta @ noise.transfer

    def run(self, epochs: int) -> np.ndarray:
        """Train ``epochs`` more epochs; then the per-member mean loss over the (noise-free) training pairs."""
        step, net, opt, grad_ = self.batch_size, self.net, self.optimizer, self._grad
        with flushed_denormals():
            for _ in range(epochs):
                x, t = self._epoch_order()
                for start in range(0, self.n_pairs, step):
                    y, acts = net.forward_train(x[:, start : start + step])
                    net.backward(acts, grad_(y, t[:, start : start + step]))
                    opt.step()
                self.epoch += 1
        return self.loss_on(self.inputs, self.targets)

    def loss_on(self, inputs: torch.Tensor, targets: torch.Tensor) -> np.ndarray:
        """Per-member mean loss on (normalised) pairs, e.g. a held-out split; trains nothing."""
        with torch.no_grad():
            return self._loss(self.net(inputs), targets.unsqueeze(0)).numpy().astype(np.float64)

    def state_dict(self) -> dict:
        """Optimizer, RNG and epoch: with the weights, all a resumed run needs to continue identically."""
        return {"optimizer": self.optimizer.state_dict(), "generator": self.generator.get_state(), "epoch": self.epoch}

    def load_state_dict(self, state: dict) -> None:
        """Inverse of ``state_dict``."""
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.epoch = int(state["epoch"])


class ModelTrainer:
    """One BC (state → action) or IBC (action → state) network, its mapping and its ``Fitter``."""

    def __init__(self, kind: str, mapping: Mapping, net: StackedMLP, fitter: Fitter, config: TrainConfig):
        self.kind, self.mapping, self.net, self.fitter, self.config = kind, mapping, net, fitter, config

    @classmethod
    def create(cls, kind: str, inputs: np.ndarray, outputs: np.ndarray, in_names: tuple[str, ...],
               out_names: tuple[str, ...], config: TrainConfig, out_lo: np.ndarray, out_hi: np.ndarray,
               mapping: Mapping | None = None, chain: Chain | None = None,
               episode_index: np.ndarray | None = None) -> ModelTrainer:
        """A fresh network for ``inputs → outputs`` (physical units); ``mapping`` reuses given normalisation;
        ``chain`` is the kinematics of TCP features (default: the simulated robot's); ``episode_index``
        (the episode of each pair, in time order) is what action chunks are cut from."""
        if kind not in MODEL_KINDS:
            raise ConfigError(f"model kind must be one of {', '.join(MODEL_KINDS)}, got {kind!r}")
        configure_torch(config.threads)
        if kind == "bc" and (config.hindsight or config.yaw_copies):
            inputs, outputs, episode_index = relabelled(inputs, outputs, episode_index, in_names, out_names, config,
                                                         chain)
        if kind == "bc" and config.chunk > 1:
            if episode_index is None:
                raise ConfigError("action chunks (--chunk > 1) need the episode of every pair; augmented pairs "
                                  "carry one action each, so chunks cannot be trained on them")
            outputs = chunk_targets(outputs, episode_index, config.chunk)
            out_names = chunk_names(out_names, config.chunk)
            out_lo, out_hi = np.tile(out_lo, config.chunk), np.tile(out_hi, config.chunk)
        if kind == "bc" and config.gripper == "sample":
            cols = [k for k, name in enumerate(out_names) if name.split(CHUNK_SEP)[0] == GRIPPER_ACTION]
            outputs = np.array(outputs, dtype=np.float64)
            outputs[:, cols] = (outputs[:, cols] > 0.5).astype(np.float64)
        if mapping is None:
            features = None
            if config.features in ("tcp", "ik"):
                ik = config.features == "ik"
                features = TcpFeatures.for_inputs(tuple(in_names), chain or robot_chain(), ik_steps=ik,
                                                  ik_clip_m=IK_NEAR_M if ik else None)
            mapping = Mapping.fit(inputs, outputs, in_names, out_names, config.parametrisation, out_lo, out_hi,
                                  features)
        generator = torch.Generator().manual_seed(config.seed + _SEED_OFFSET[kind])
        out_dim = len(out_names) * (2 if kind == "ibc" else 1)
        net = StackedMLP(mapping.in_dim, out_dim, config.net, generator)
        noise = None
        if kind == "bc" and config.state_noise_rad > 0:
            m = mapping.noise_transfer()
            paired = np.abs(m).sum(axis=1) > 0
            if paired.any():
                noise = InputNoise(torch.from_numpy(np.asarray(inputs, dtype=np.float32)),
                                   torch.from_numpy((paired * config.state_noise_rad).astype(np.float32)),
                                   mapping.input_encoder(), torch.from_numpy(m.astype(np.float32)))
        x, t = mapping.encode_inputs(inputs), mapping.encode_targets(inputs, outputs)
        fitter = Fitter(net, torch.from_numpy(x), torch.from_numpy(t), "mse" if kind == "bc" else "nll",
                        config.batch_size, config.lr, generator, noise)
        return cls(kind, mapping, net, fitter, config)

    @property
    def epoch(self) -> int:
        return self.fitter.epoch

    def train(self, epochs: int) -> np.ndarray:
        """``epochs`` more epochs; then the per-member loss over the training pairs."""
        return self.fitter.run(epochs)

    @property
    def model(self) -> BCPolicy | IBCModel:
        """The trained model; it shares the weights, so it follows further training."""
        if self.kind == "bc":
            return BCPolicy(self.net, self.mapping, self.config.gripper, self.config.chunk_exec or self.config.chunk)
        return IBCModel(self.net, self.mapping)

    def to_record(self) -> dict:
        """The model record plus what resuming needs (kind, config, optimizer, RNG, epoch)."""
        record = self.model.to_record()
        record.update(kind=self.kind, config=self.config.to_dict(), trainer=self.fitter.state_dict())
        return record

    @classmethod
    def from_record(cls, record: dict, inputs: np.ndarray, outputs: np.ndarray,
                    episode_index: np.ndarray | None = None) -> ModelTrainer:
        """Resume from ``to_record``'s output on the same training pairs."""
        from vrimit_tui.learning.errors import CheckpointError

        try:
            config = TrainConfig.from_dict(record["config"])
            mapping = Mapping.from_dict(record["mapping"])
            base = base_names(mapping.out_names)
            trainer = cls.create(record["kind"], inputs, outputs, mapping.in_names, base, config,
                                 mapping.out_lo[: len(base)], mapping.out_hi[: len(base)], mapping=mapping,
                                 episode_index=episode_index)
            load_params(trainer.net, record["params"])
            trainer.fitter.load_state_dict(record["trainer"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f"the training record is incomplete or damaged ({type(exc).__name__}: {exc})") from None
        return trainer


def relabelled(inputs: np.ndarray, outputs: np.ndarray, episode_index: np.ndarray | None,
                in_names: tuple[str, ...], out_names: tuple[str, ...], config: TrainConfig,
                chain: Chain | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The BC pairs with the hindsight and yaw episodes of ``relabel.expand`` (the same for the same seed)."""
    from vrimit_tui.learning.data import bounds_for
    from vrimit_tui.learning.relabel import expand

    if episode_index is None:
        raise ConfigError("hindsight and yaw copies need the episode of every pair; augmented pairs carry one "
                          "action each, so they cannot be relabelled")
    lo, hi = bounds_for(("q1",))
    chain = chain or robot_chain()

    def fk(q: np.ndarray) -> np.ndarray:
        return chain.tcp_position(torch.from_numpy(np.asarray(q, dtype=np.float64))).numpy()

    done = expand(inputs, outputs, episode_index, tuple(in_names), tuple(out_names), fk,
                  hindsight=config.hindsight, yaw_copies=config.yaw_copies, yaw_range_rad=config.yaw_range_rad,
                  q1_limits=(float(lo[0]), float(hi[0])), seed=config.seed)
    return done.states, done.actions, done.episode_index


def chunk_targets(actions: np.ndarray, episode_index: np.ndarray, k: int) -> np.ndarray:
    """``(N, A·k)``: for every pair the next ``k`` actions of its episode, the last one repeated past its end."""
    a = np.asarray(actions, dtype=np.float64)
    ep = np.asarray(episode_index)
    if ep.shape != (a.shape[0],) or np.any(np.diff(ep) < 0):
        raise ConfigError("episode_index must give each pair's episode, episodes one after another")
    rows = np.arange(a.shape[0])
    last = np.searchsorted(ep, ep, side="right") - 1
    ahead = np.minimum(rows[:, None] + np.arange(k)[None, :], last[:, None])
    return a[ahead].reshape(a.shape[0], -1)


def fit_bc(states: np.ndarray, actions: np.ndarray, state_names: tuple[str, ...], action_names: tuple[str, ...],
           config: TrainConfig, action_lo: np.ndarray, action_hi: np.ndarray) -> ModelTrainer:
    """Train a BC policy π: state → action for ``config.epochs`` epochs."""
    trainer = ModelTrainer.create("bc", states, actions, state_names, action_names, config, action_lo, action_hi)
    trainer.train(config.epochs)
    return trainer


def fit_ibc(states: np.ndarray, actions: np.ndarray, state_names: tuple[str, ...], action_names: tuple[str, ...],
            config: TrainConfig, state_lo: np.ndarray, state_hi: np.ndarray) -> ModelTrainer:
    """Train the IBC model f: action → Gaussian over the state, for ``config.epochs`` epochs."""
    trainer = ModelTrainer.create("ibc", actions, states, action_names, state_names, config, state_lo, state_hi)
    trainer.train(config.epochs)
    return trainer


class StopFlag:
    """Set by Ctrl-C (SIGINT) inside ``deferred_interrupt``; the training loop stops at the next epoch boundary."""

    def __init__(self) -> None:
        self.requested = False
        self.immediate = False
        """While set (``stopping_at_once``), a stop request also raises KeyboardInterrupt."""

    @contextmanager
    def stopping_at_once(self) -> Iterator[None]:
        """Within this block the first Ctrl-C raises KeyboardInterrupt as well: for work that cannot
        poll the flag, such as an evaluation, which then ends its workers and keeps what finished."""
        self.immediate = True
        try:
            yield
        finally:
            self.immediate = False


@contextmanager
def deferred_interrupt() -> Iterator[StopFlag]:
    """Turn the first Ctrl-C into a stop request, so training ends on a whole epoch and checkpoints it.

    A second Ctrl-C interrupts at once (the last checkpoint on disk stays valid: writes are atomic),
    and so does the first inside ``StopFlag.stopping_at_once``.
    Outside the main thread signals cannot be caught, and the flag simply never fires.
    """
    flag = StopFlag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: object) -> None:
        again = flag.requested
        flag.requested = True
        if again or flag.immediate:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)
