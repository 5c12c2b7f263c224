"""The paper's two-stage demo augmentation (section 3, Figure 2).

Stage 1 trains BC π_θ: s → a and IBC f_φ: a → s on the demos. Stage 2 takes every demo state
s_E and draws ``per_state`` new pairs: a = π*(s_E), s' ~ f*(a), a' = π*(s'). New states and
actions are held within the bounds of their mappings (the joint limits, the gripper's [0, 1]),
and the report says how far the new states lie from the demo states they came from.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vrimit_tui import __version__
from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.data import AUGMENTED_LABEL_PREFIX, DemoSet
from vrimit_tui.learning.errors import DataError
from vrimit_tui.learning.policy import BCPolicy, IBCModel, residual_pairs
from vrimit_tui.learning.train import STOP_CHECK_EPOCHS, ModelTrainer, StopFlag, TrainConfig
from vrimit_tui.store.episode import Episode


@dataclass(frozen=True)
class AugmentConfig:
    """Stage 2: how many pairs per demo state, and how wide the IBC samples spread."""

    per_state: int = 4
    """New pairs drawn per demo state (k)."""
    std_scale: float = 1.0
    """Multiplies the IBC std when sampling s' (1 = the learned distribution)."""
    seed: int = 0
    """Seeds the IBC samples."""

    def __post_init__(self) -> None:
        if not isinstance(self.per_state, int) or not 1 <= self.per_state <= 1000:
            raise ConfigError(f"pairs per state must be an integer in 1..1000, got {self.per_state}")
        if not (math.isfinite(self.std_scale) and 0 <= self.std_scale <= 10):
            raise ConfigError(f"IBC std scale must be in [0, 10], got {self.std_scale}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed}")


@dataclass(frozen=True)
class AugmentResult:
    """The augmented pairs, where each came from, and how far they moved."""

    states: np.ndarray
    """``(M, S)`` new states s'."""
    actions: np.ndarray
    """``(M, A)`` their actions a' = π*(s')."""
    source_row: np.ndarray
    """``(M,)`` row of the demo pair each new pair was drawn from."""
    report: dict


def train_stage1(states: np.ndarray, actions: np.ndarray, state_names: tuple[str, ...],
                 action_names: tuple[str, ...], config: TrainConfig,
                 state_bounds: tuple[np.ndarray, np.ndarray],
                 action_bounds: tuple[np.ndarray, np.ndarray],
                 episode_index: np.ndarray | None = None) -> tuple[ModelTrainer, ModelTrainer]:
    """BC and IBC trainers built on the demos (not yet trained: the caller runs epochs and checkpoints)."""
    bc = ModelTrainer.create("bc", states, actions, state_names, action_names, config, *action_bounds,
                             episode_index=episode_index)
    ibc = ModelTrainer.create("ibc", actions, states, action_names, state_names, config, *state_bounds)
    return bc, ibc


def _percentiles(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {}
    p50, p95 = np.percentile(values, [50, 95])
    return {"mean": round(float(values.mean()), 6), "p50": round(float(p50), 6),
            "p95": round(float(p95), 6), "max": round(float(values.max()), 6)}


def augment_pairs(bc: BCPolicy, ibc: IBCModel, demo_states: np.ndarray, demo_actions: np.ndarray,
                  config: AugmentConfig) -> AugmentResult:
    """Stage 2 on every demo state; the report compares the new pairs with the demo pairs."""
    s_e = np.asarray(demo_states, dtype=np.float64)
    a_e = np.asarray(demo_actions, dtype=np.float64)
    if s_e.ndim != 2 or s_e.shape[0] < 1 or a_e.shape[0] != s_e.shape[0]:
        raise ConfigError(f"augmentation needs demo states and actions of equal length, got {s_e.shape}, {a_e.shape}")
    if bc.state_names != ibc.mapping.out_names or bc.action_names != ibc.mapping.in_names:
        raise ConfigError("the BC and IBC models were trained on different state/action layouts")
    rng = np.random.default_rng(config.seed)
    k = config.per_state
    a = bc.predict(s_e)
    s_new = ibc.sample(a, k, rng, config.std_scale).reshape(-1, s_e.shape[1])
    a_new = bc.predict(s_new)
    source = np.repeat(np.arange(s_e.shape[0]), k)

    names = bc.state_names
    joint_cols = [j for j, partner in enumerate(residual_pairs(bc.action_names, names)) if partner >= 0]
    other_cols = [j for j in range(len(names)) if j not in joint_cols]
    dev = s_new - s_e[source]
    lo, hi = ibc.mapping.out_lo, ibc.mapping.out_hi
    at_bound = (np.isfinite(lo) & (s_new <= lo)) | (np.isfinite(hi) & (s_new >= hi))
    within = bool(np.all(s_new >= lo) and np.all(s_new <= hi)
                  and np.all(a_new >= bc.mapping.out_lo) and np.all(a_new <= bc.mapping.out_hi))
    report = {
        "demo_pairs": int(s_e.shape[0]),
        "augmented_pairs": int(s_new.shape[0]),
        "per_state": k,
        "std_scale": config.std_scale,
        "bc_fit_mean_abs_error": dict(zip(bc.action_names, np.round(np.abs(a - a_e).mean(axis=0), 6).tolist(),
                                          strict=True)),
        "state_mean_abs_deviation": dict(zip(names, np.round(np.abs(dev).mean(axis=0), 6).tolist(), strict=True)),
        "joint_deviation_l2_rad": _percentiles(np.linalg.norm(dev[:, joint_cols], axis=1)) if joint_cols else {},
        "other_deviation_l2": _percentiles(np.linalg.norm(dev[:, other_cols], axis=1)) if other_cols else {},
        "action_mean_abs_change": dict(zip(bc.action_names, np.round(np.abs(a_new - a_e[source]).mean(axis=0),
                                                                     6).tolist(), strict=True)),
        "fraction_of_state_fields_at_a_bound": round(float(at_bound.mean()), 6),
        "within_bounds": within,
    }
    return AugmentResult(s_new, a_new, source, report)


def augmented_episodes(demos: DemoSet, result: AugmentResult, operator: str = "augment") -> list[Episode]:
    """One augmented episode per demo with pairs drawn from it: source ``augmented``, labelled with the
    demo's id (``from ep-00003``), each pair at the time of the demo pair it came from."""
    episode_of_row = demos.episode_index[result.source_row]
    now = time.time()
    episodes = []
    for k, demo_id in enumerate(demos.episode_ids):
        rows = np.flatnonzero(episode_of_row == k)
        if rows.size == 0:
            continue
        rows = rows[np.argsort(result.source_row[rows], kind="stable")]
        episodes.append(Episode(
            task=demos.task, state_names=demos.state_names, action_names=demos.action_names,
            state=result.states[rows].astype(np.float32), action=result.actions[rows].astype(np.float32),
            t_s=demos.t_s[result.source_row[rows]], lost=np.zeros(rows.size, dtype=bool),
            operator=operator, source="augmented", success=None, label=f"{AUGMENTED_LABEL_PREFIX}{demo_id}",
            created_unix_s=now,
        ))
    return episodes


def write_augmented(store_path: str | Path, episodes: list[Episode], *, replace: bool = False) -> list[str]:
    """Save augmented episodes into their own store (created when absent); returns their ids.

    An augmented episode already drawn from the same demo is refused, or discarded with ``replace``,
    so a store never holds two augmentations of one demo.
    """
    from vrimit_tui.store.store import DemoStore

    labels = {ep.label for ep in episodes}
    with DemoStore.open(store_path, writable=True, create=True) as store:
        clash = [i for i in store.episodes(status="kept", source="augmented") if i.label in labels]
        if clash and not replace:
            raise DataError(f"{store_path} already holds augmented pairs from {len(clash)} of these demos "
                            f"({clash[0].label}, …); pass --replace to discard them first")
        for info in clash:
            store.discard(info.id)
        return [store.append_episode(ep) for ep in episodes]


@dataclass(frozen=True)
class AugmentJobConfig:
    """``vrimit augment``: which demos, the stage-1 training, stage 2, and where everything goes."""

    store: Path
    task: str
    out: Path
    """The store the augmented pairs go into (never the demo store)."""
    checkpoint: Path
    """The stage-1 checkpoint (BC and IBC), resumable."""
    demos: int | None = None
    include_failed: bool = False
    train: TrainConfig = field(default_factory=TrainConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    checkpoint_every: int = 500
    replace: bool = False
    skip_damaged: bool = False
    """Leave out demos that do not read back as saved (``vrimit demos verify``) instead of refusing."""

    def __post_init__(self) -> None:
        if Path(self.out).resolve() == Path(self.store).resolve():
            raise ConfigError("augmented pairs go into a store of their own: --out must differ from --store")
        if not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 1:
            raise ConfigError(f"checkpoint every must be an integer >= 1, got {self.checkpoint_every}")


class AugmentJob:
    """Stage 1 (BC and IBC, trained in step and checkpointed), then stage 2 into the augmented store."""

    def __init__(self, config: AugmentJobConfig, *, resume: bool = False, epochs: int | None = None) -> None:
        """Start stage 1, or ``resume`` it from ``config.checkpoint`` (its demos, networks and settings)
        and train to ``epochs`` (default: its own target)."""
        from vrimit_tui.learning.checkpoint import load_checkpoint
        from vrimit_tui.learning.data import bounds_for, load_demos

        self.config = config
        path = Path(config.checkpoint)
        if path.exists() and not resume:
            raise ConfigError(f"{path} already holds a stage-1 checkpoint; pass --resume to continue from it "
                              "or choose another --checkpoint")
        if resume and path.exists():
            ckpt = load_checkpoint(path, kind="augment")
            if ckpt.task != config.task:
                raise ConfigError(f"{path} was trained on task {ckpt.task!r}, not {config.task!r}")
            self.demos = load_demos(ckpt.payload["sources"]["demos"]["store"], config.task,
                                    ids=tuple(ckpt.payload["sources"]["demos"]["episode_ids"]))
            self.bc = ModelTrainer.from_record(ckpt.model("bc"), self.demos.states, self.demos.actions,
                                               self.demos.episode_index)
            self.ibc = ModelTrainer.from_record(ckpt.model("ibc"), self.demos.actions, self.demos.states)
            self.epochs = max(int(ckpt.payload["epochs"]) if epochs is None else epochs, self.bc.epoch)
        else:
            self.demos = load_demos(config.store, config.task, demos=config.demos,
                                    include_failed=config.include_failed, skip_damaged=config.skip_damaged)
            self.bc, self.ibc = train_stage1(
                self.demos.states, self.demos.actions, self.demos.state_names, self.demos.action_names,
                config.train, bounds_for(self.demos.state_names), bounds_for(self.demos.action_names),
                self.demos.episode_index)
            self.epochs = config.train.epochs

    def save(self) -> Path:
        """Write the stage-1 checkpoint atomically."""
        from vrimit_tui.learning.checkpoint import save_checkpoint

        return save_checkpoint(self.config.checkpoint, {
            "kind": "augment", "task": self.config.task, "vrimit_version": __version__,
            "state_names": list(self.demos.state_names), "action_names": list(self.demos.action_names),
            "sources": {"demos": self.demos.sources()}, "epoch": self.bc.epoch, "epochs": self.epochs,
            "models": {"bc": self.bc.to_record(), "ibc": self.ibc.to_record()},
        })

    def run_stage1(self, stop: StopFlag | None = None,
                   on_epoch: Callable[[int, float, float], None] | None = None) -> bool:
        """Train BC and IBC to ``epochs`` side by side; False when stopped early (the checkpoint is saved).

        ``on_epoch(epoch, bc_loss, ibc_loss)`` follows every ``STOP_CHECK_EPOCHS`` epochs.
        """
        while self.bc.epoch < self.epochs:
            if stop is not None and stop.requested:
                self.save()
                return False
            n = min(STOP_CHECK_EPOCHS, self.epochs - self.bc.epoch)
            bc_loss = float(self.bc.train(n).mean())
            ibc_loss = float(self.ibc.train(n).mean())
            if self.bc.epoch % self.config.checkpoint_every == 0:
                self.save()
            if on_epoch is not None:
                on_epoch(self.bc.epoch, bc_loss, ibc_loss)
        self.save()
        return True

    def augment(self) -> dict:
        """Stage 2 on every demo state, saved into the augmented store; the report, with the new ids."""
        result = augment_pairs(self.bc.model, self.ibc.model, self.demos.states, self.demos.actions,
                               self.config.augment)
        ids = write_augmented(self.config.out, augmented_episodes(self.demos, result), replace=self.config.replace)
        return {
            "task": self.config.task, "demo_store": self.demos.store, "augmented_store": str(self.config.out),
            "stage1_checkpoint": str(self.config.checkpoint), "stage1_epochs": self.bc.epoch,
            "demos": len(self.demos.episode_ids), "augmented_episode_ids": ids,
            "skipped_damaged": list(self.demos.skipped_damaged), **result.report,
        }
