"""The networks and losses of BC and IBC: a stacked ensemble MLP with a hand-written backward pass.

On ~70 k parameters and minibatches of 64, autograd's per-operation bookkeeping costs more than
the arithmetic, so the MLP computes its own gradients (a handful of batched matmuls, checked
against autograd in the tests) into one flat parameter that one fused Adam step updates. Every
network is a stack of ``members`` independent MLPs of one shape, evaluated together with ``bmm``:
an ensemble costs little more than one network.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import torch

from vrimit_tui.errors import ConfigError

LOG_STD_MIN = -5.0
"""Soft lower bound of the IBC head's log-std, in normalised units (σ ≥ ~0.007 std of the data)."""
LOG_STD_MAX = 1.0
"""Soft upper bound of the IBC head's log-std (σ ≤ ~2.7 std of the data)."""
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclass(frozen=True, slots=True)
class MLPConfig:
    """Shape of a network: hidden layer widths and the number of ensemble members."""

    hidden: tuple[int, ...] = (256, 256)
    """Widths of the hidden ReLU layers (the issue's default: 2 × 256)."""
    members: int = 1
    """Independent networks trained side by side; predictions are their mean."""

    def __post_init__(self) -> None:
        hidden = tuple(self.hidden)
        if not hidden or any(not isinstance(h, int) or h < 1 or h > 8192 for h in hidden):
            raise ConfigError(f"hidden layer widths must be integers in 1..8192, got {list(self.hidden)}")
        object.__setattr__(self, "hidden", hidden)
        if not isinstance(self.members, int) or not 1 <= self.members <= 64:
            raise ConfigError(f"ensemble members must be an integer in 1..64, got {self.members}")


class StackedMLP(torch.nn.Module):
    """``members`` ReLU MLPs ``in_dim → hidden… → out_dim`` with all weights in one flat parameter.

    ``forward`` takes ``(B, in_dim)`` (the same inputs for every member) or ``(members, B, in_dim)``
    and returns ``(members, B, out_dim)``. ``forward_train`` + ``backward`` write the gradient of a
    loss into ``flat.grad`` without autograd.
    """

    def __init__(self, in_dim: int, out_dim: int, config: MLPConfig, generator: torch.Generator | None = None):
        super().__init__()
        if in_dim < 1 or out_dim < 1:
            raise ConfigError(f"network input and output sizes must be >= 1, got {in_dim} and {out_dim}")
        self.in_dim, self.out_dim, self.config = int(in_dim), int(out_dim), config
        sizes = (self.in_dim, *config.hidden, self.out_dim)
        e = config.members
        shapes = []
        for fan_in, fan_out in itertools.pairwise(sizes):
            shapes += [(e, fan_in, fan_out), (e, 1, fan_out)]
        total = sum(math.prod(s) for s in shapes)
        self.flat = torch.nn.Parameter(torch.empty(total, dtype=torch.float32))
        self.flat.grad = torch.zeros_like(self.flat)
        self._params = self._views(self.flat.detach(), shapes)
        self._grads = self._views(self.flat.grad, shapes)
        self.reset_parameters(generator)

    @staticmethod
    def _views(buffer: torch.Tensor, shapes: list[tuple[int, ...]]) -> list[torch.Tensor]:
        views, offset = [], 0
        for shape in shapes:
            n = math.prod(shape)
            views.append(buffer[offset : offset + n].view(shape))
            offset += n
        return views

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """PyTorch's ``nn.Linear`` initialisation: weights and biases uniform in ±1/√fan_in."""
        with torch.no_grad():
            for w, b in zip(self._params[0::2], self._params[1::2], strict=True):
                bound = 1.0 / math.sqrt(w.shape[1])
                w.uniform_(-bound, bound, generator=generator)
                b.uniform_(-bound, bound, generator=generator)

    def _expand(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            return x.unsqueeze(0).expand(self.config.members, -1, -1)
        if x.dim() != 3 or x.shape[0] != self.config.members:
            raise ConfigError(f"network input must be (B, {self.in_dim}) or ({self.config.members}, B, {self.in_dim}),"
                              f" got {tuple(x.shape)}")
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Outputs of every member, ``(members, B, out_dim)``; no gradient is recorded."""
        return self.forward_train(x)[0]

    def forward_train(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Outputs and the layer inputs ``backward`` needs (``x`` first, then each hidden activation)."""
        h = self._expand(x)
        p = self._params
        acts = [h]
        last = len(p) // 2 - 1
        for layer in range(last):
            h = torch.baddbmm(p[2 * layer + 1], h, p[2 * layer]).relu_()
            acts.append(h)
        return torch.baddbmm(p[2 * last + 1], h, p[2 * last]), acts

    def backward(self, acts: list[torch.Tensor], grad_out: torch.Tensor) -> None:
        """Write d loss / d parameters into ``flat.grad`` from d loss / d outputs ``(members, B, out_dim)``."""
        p, g = self._params, self._grads
        grad = grad_out
        for layer in range(len(acts) - 1, -1, -1):
            h = acts[layer]
            torch.bmm(h.mT, grad, out=g[2 * layer])
            torch.sum(grad, dim=1, keepdim=True, out=g[2 * layer + 1])
            if layer:
                # The ReLU gate: a unit that was zero passes no gradient back.
                grad = torch.ops.aten.threshold_backward(torch.bmm(grad, p[2 * layer].mT), h, 0.0)


def mse_grad_(y: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Gradient of the per-member loss mean_b ‖target − y‖² w.r.t. ``y``, computed in place in ``y``."""
    return y.sub_(target).mul_(2.0 / y.shape[1])


def mse_loss(y: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-member BC loss mean_b ‖target − y‖² ``(members,)`` (the paper's L_BC, per pair)."""
    return (y - target).square_().sum(dim=2).mean(dim=1)


def bounded_log_std(raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Log-std softly held within [LOG_STD_MIN, LOG_STD_MAX] (as in PETS), and its derivative."""
    upper = LOG_STD_MAX - torch.nn.functional.softplus(LOG_STD_MAX - raw)
    log_std = LOG_STD_MIN + torch.nn.functional.softplus(upper - LOG_STD_MIN)
    d = torch.sigmoid(LOG_STD_MAX - raw).mul_(torch.sigmoid(upper - LOG_STD_MIN))
    return log_std, d


def gaussian_nll_grad_(out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Gradient of the per-member Gaussian NLL w.r.t. ``out`` (mean, then raw log-std), in place in ``out``."""
    dim = target.shape[-1]
    mean, raw = out[..., :dim], out[..., dim:]
    log_std, d_log_std = bounded_log_std(raw)
    inv_var = log_std.mul_(-2.0).exp_()
    diff = mean.sub_(target).mul_(inv_var)
    # d/d log σ of ½ z² + log σ is 1 − z², with z² = diff² σ² here.
    raw.copy_(diff.square().div_(inv_var).neg_().add_(1.0).mul_(d_log_std))
    return out.mul_(1.0 / out.shape[1])


def gaussian_nll(out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-member Gaussian negative log-likelihood mean_b Σ_d ``(members,)``, normalised units.

    ``out`` holds the mean then the raw log-std ``(members, B, 2D)``; with a fixed std the loss is
    the paper's L_IBC = Σ‖s_E − s‖² up to scale and a constant.
    """
    dim = target.shape[-1]
    log_std, _ = bounded_log_std(out[..., dim:])
    z2 = (out[..., :dim] - target).square_().mul_(torch.exp(-2.0 * log_std))
    return (0.5 * z2 + log_std).sum(dim=2).mean(dim=1) + dim * _HALF_LOG_2PI


@dataclass(frozen=True)
class Normalizer:
    """Per-feature affine normalisation ``(x − mean) / std``, fitted on training data."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, min_std: float) -> Normalizer:
        """Mean and std over rows of ``x``; a std below ``min_std`` (a constant feature) becomes ``min_std``."""
        data = np.asarray(x, dtype=np.float64)
        if data.ndim != 2 or data.shape[0] < 1:
            raise ConfigError(f"normalisation needs a non-empty 2-D array, got shape {data.shape}")
        return cls(data.mean(axis=0), np.maximum(data.std(axis=0), min_std))

    def to_dict(self) -> dict[str, list[float]]:
        """JSON- and checkpoint-ready form."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        """Inverse of ``to_dict``."""
        return cls(np.asarray(d["mean"], dtype=np.float64), np.asarray(d["std"], dtype=np.float64))
