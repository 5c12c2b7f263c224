"""Training pairs from demo stores: the kept demos of a task, and the augmented pairs drawn from them.

Augmented pairs live in a store of their own (``source = augmented``), one episode per demo it was
drawn from, whose label names that demo (``from ep-00003``); training on demos + augmentation
takes only the augmented episodes whose source demo is among the demos in use, so a sweep over
the number of demos never leaks pairs of a demo it left out. A damaged episode (a chunk that does
not read back as saved) stops loading with a message naming it, unless ``skip_damaged`` leaves it
out (``left_out["damaged"]``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vrimit_tui.errors import ConfigError
from vrimit_tui.learning.errors import DataError
from vrimit_tui.store.episode import INTERRUPTED_LABEL

AUGMENTED_LABEL_PREFIX = "from "
"""An augmented episode's label: this prefix and the id of the demo its pairs were drawn from."""
GRIPPER_NAMES: tuple[str, ...] = ("gripper", "gripper_open")
"""Fields that are a gripper opening in [0, 1]."""


@dataclass(frozen=True)
class DemoSet:
    """Pairs of some episodes of one task, and where they came from."""

    store: str
    """Absolute path of the store."""
    task: str
    episode_ids: tuple[str, ...]
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    states: np.ndarray
    """``(N, S)`` float64."""
    actions: np.ndarray
    """``(N, A)`` float64."""
    episode_index: np.ndarray
    """``(N,)`` position in ``episode_ids`` of each pair's episode."""
    t_s: np.ndarray
    """``(N,)`` time of each pair within its episode [s]."""
    left_out: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Episodes of the task not taken, by reason (``failed``, ``discarded``, ``beyond_demos``: past ``demos``)."""

    @property
    def skipped_damaged(self) -> tuple[str, ...]:
        """Damaged episodes left out (``skip_damaged``)."""
        return self.left_out.get("damaged", ())

    @property
    def n_pairs(self) -> int:
        return int(self.states.shape[0])

    def sources(self) -> dict:
        """The provenance a checkpoint records."""
        return {"store": self.store, "episode_ids": list(self.episode_ids), "pairs": self.n_pairs,
                "left_out": {reason: list(ids) for reason, ids in self.left_out.items()}}


def bounds_for(names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bound of each named field: the URDF joint limits for ``qK`` and ``qK_next``,
    [0, 1] for a gripper opening, unbounded otherwise."""
    from vrimit_tui.robot.model import arm_joint_limits

    limits = arm_joint_limits()
    joint_names = [f"q{k + 1}" for k in range(len(limits.names))]
    lo, hi = np.full(len(names), -np.inf), np.full(len(names), np.inf)
    for i, name in enumerate(names):
        base = name.removesuffix("_next")
        if base in joint_names:
            j = joint_names.index(base)
            lo[i], hi[i] = limits.lower_rad[j], limits.upper_rad[j]
        elif name in GRIPPER_NAMES:
            lo[i], hi[i] = 0.0, 1.0
    return lo, hi


def _read(store, infos, what: str, *, skip_damaged: bool | None = False, want: int | None = None) -> DemoSet:
    """The pairs of ``infos`` (the first ``want`` readable ones when given), in order. ``skip_damaged``
    None: these exact episodes are needed (a resumed run), so none may be skipped."""
    from vrimit_tui.store.errors import EpisodeDamagedError

    if not infos:
        raise DataError(f"{store.path} holds no {what}")
    schema = store.schema
    used, skipped, states, actions, index, t_s = [], [], [], [], [], []
    for info in infos:
        if want is not None and len(used) == want:
            break
        try:
            ep = store.get_episode(info.id, with_traj=False, with_raw=False)
        except EpisodeDamagedError as exc:
            if not skip_damaged:
                hint = "" if skip_damaged is None else "; or leave damaged episodes out with --skip-damaged"
                raise EpisodeDamagedError(exc.message + hint, episode_id=exc.episode_id, array=exc.array) from None
            skipped.append(info.id)
            continue
        states.append(ep.state.astype(np.float64))
        actions.append(ep.action.astype(np.float64))
        index.append(np.full(ep.n_pairs, len(used), dtype=np.int64))
        t_s.append(ep.t_s.astype(np.float64))
        used.append(info)
    if not used or (want is not None and len(used) < want):
        have = f"{len(used)} readable" if used else "none readable"
        raise DataError(f"{store.path}: of its {what}, {have} ({len(skipped)} damaged and left out: "
                        f"{', '.join(skipped)}){f', {want} were asked for' if want is not None else ''}")
    return DemoSet(
        str(Path(store.path).resolve()), infos[0].task, tuple(i.id for i in used),
        tuple(schema.state_names), tuple(schema.action_names),
        np.vstack(states), np.vstack(actions), np.concatenate(index), np.concatenate(t_s),
        {"damaged": tuple(skipped)} if skipped else {},
    )


@dataclass(frozen=True, slots=True)
class DemoCounts:
    """What training would take of a store's kept demos of one task, and what it would leave out why."""

    kept: int = 0
    succeeded: int = 0
    failed: int = 0
    """Kept demos that failed their task: left out unless ``include_failed``."""
    interrupted: int = 0
    """Kept demos the engine saved by itself (``INTERRUPTED_LABEL``), not yet reviewed: always left out."""
    unknown: int = 0
    """Kept demos whose success nobody judged: used."""

    @staticmethod
    def of(infos: list, task: str) -> DemoCounts:
        """The counts of ``infos`` (a store's ``EpisodeInfo`` records) for ``task``."""
        kept = [i for i in infos if i.task == task and i.status == "kept" and i.source != "augmented"]
        interrupted = [i for i in kept if i.label == INTERRUPTED_LABEL]
        reviewed = [i for i in kept if i.label != INTERRUPTED_LABEL]
        return DemoCounts(len(kept), sum(i.success is True for i in reviewed),
                          sum(i.success is False for i in reviewed), len(interrupted),
                          sum(i.success is None for i in reviewed))

    def usable(self, include_failed: bool = False) -> int:
        """How many demos training takes."""
        return self.succeeded + self.unknown + (self.failed if include_failed else 0)

    def describe(self, include_failed: bool = False) -> str:
        """``17 kept: 10 succeeded, 7 failed (left out; …)``: what a form shows beside its demos field."""
        parts = [f"{self.succeeded} succeeded"]
        if self.failed:
            parts.append(f"{self.failed} failed ({'included' if include_failed else 'left out'})")
        if self.unknown:
            parts.append(f"{self.unknown} not judged")
        if self.interrupted:
            parts.append(f"{self.interrupted} interrupted (left out until relabelled)")
        return f"{self.kept} kept: " + ", ".join(parts)

    def refusal(self, task: str, include_failed: bool = False) -> str | None:
        """Why training would find no demo (None when it finds some)."""
        if self.usable(include_failed):
            return None
        if not self.kept:
            return f"no kept {task!r} demos yet: record and save some first"
        why = []
        if self.failed and not include_failed:
            why.append(f"{self.failed} failed (include failed demos to train on them)")
        if self.interrupted:
            why.append(f"{self.interrupted} interrupted (relabel them in the demos screen once reviewed)")
        return f"no kept {task!r} demo succeeded; " + "; ".join(why)


def load_demos(store_path: str | Path, task: str, *, demos: int | None = None, include_failed: bool = False,
               ids: tuple[str, ...] | None = None, skip_damaged: bool = False) -> DemoSet:
    """The kept human or scripted demos of ``task`` (never augmented ones), in store order.

    ``demos`` takes the first that many (readable ones, with ``skip_damaged``); demos known to have
    failed their task are left out unless ``include_failed``, and demos the engine saved by itself
    (``interrupted``) until the operator relabels them; ``ids`` (from a checkpoint) names
    exactly the episodes to take, so none of them is ever skipped.
    """
    from vrimit_tui.store.store import DemoStore

    if demos is not None and demos < 1:
        raise ConfigError(f"the number of demos must be >= 1, got {demos}")
    with DemoStore.open(store_path) as store:
        if ids is not None:
            infos = [store.info(i) for i in ids]
            _check_demo_seeds(store_path, infos)
            return _read(store, infos, f"kept {task!r} demos", skip_damaged=None)
        every = [i for i in store.episodes(task=task) if i.source != "augmented"]
        kept = [i for i in every if i.status == "kept"]
        reviewed = [i for i in kept if i.label != INTERRUPTED_LABEL]
        infos = [i for i in reviewed if include_failed or i.success is not False]
        if not infos:
            refusal = DemoCounts.of(every, task).refusal(task, include_failed)
            raise DataError(f"{store_path}: {refusal}".replace("include failed demos", "--include-failed"))
        if demos is not None and len(infos) < demos:
            raise DataError(f"{store_path} holds {len(infos)} usable {task!r} demos, {demos} were asked for")
        taken = _read(store, infos, f"kept {task!r} demos", skip_damaged=skip_damaged, want=demos)
    used, damaged = set(taken.episode_ids), set(taken.skipped_damaged)
    _check_demo_seeds(store_path, [i for i in infos if i.id in used])
    left_out = {"failed": tuple(i.id for i in reviewed if not include_failed and i.success is False),
                "interrupted": tuple(i.id for i in kept if i.label == INTERRUPTED_LABEL),
                "discarded": tuple(i.id for i in every if i.status != "kept"),
                "damaged": taken.skipped_damaged,
                "beyond_demos": tuple(i.id for i in infos if i.id not in used and i.id not in damaged)}
    return replace(taken, left_out={reason: ids for reason, ids in left_out.items() if ids})


def _check_demo_seeds(store_path: str | Path, infos: list) -> None:
    """DataError if a demo shows an evaluation or held-out scene: training on it would inflate every score."""
    from vrimit_tui.tasks.seeds import EVAL_SEED_BASE

    bad = [f"{i.id} (seed {i.seed})" for i in infos if i.seed is not None and not 0 <= i.seed < EVAL_SEED_BASE]
    if bad:
        raise DataError(f"{store_path}: {', '.join(bad[:5])}{' …' if len(bad) > 5 else ''} recorded a scene from the "
                        f"evaluation or held-out seed range (>= {EVAL_SEED_BASE}); discard those demos before training")


def load_augmented(store_path: str | Path, task: str, demo_ids: tuple[str, ...], *,
                   skip_damaged: bool = False) -> DemoSet:
    """The kept augmented pairs of ``task`` drawn from the demos ``demo_ids``."""
    from vrimit_tui.store.store import DemoStore

    wanted = set(demo_ids)
    with DemoStore.open(store_path) as store:
        infos = [i for i in store.episodes(task=task, status="kept", source="augmented")
                 if i.label.removeprefix(AUGMENTED_LABEL_PREFIX) in wanted]
        return _read(store, infos, f"augmented {task!r} pairs drawn from the {len(wanted)} demos in use",
                     skip_damaged=skip_damaged)


def combine(demos: DemoSet, augmented: DemoSet | None) -> tuple[np.ndarray, np.ndarray]:
    """States and actions to train on: the demos, then the augmented pairs (layouts must agree)."""
    if augmented is None:
        return demos.states, demos.actions
    if (augmented.state_names, augmented.action_names) != (demos.state_names, demos.action_names):
        raise DataError("the augmented store's state/action layout differs from the demo store's")
    return np.vstack([demos.states, augmented.states]), np.vstack([demos.actions, augmented.actions])
