"""What the operator asks for, as the ``vrimit`` command line a job runs: train, augment, evaluate.

Each spec checks its values the way the command would (one-line ConfigError), so a form can say
what is wrong before anything starts, and turns itself into the command's arguments and a line
that describes it. Defaults are sized for an operator waiting at the app on a small machine
(minutes, not the paper's hours): the command line's own defaults stay the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from vrimit_tui.errors import ConfigError
from vrimit_tui.evaluation.policies import check_policy_spec
from vrimit_tui.learning.checkpoint import CHECKPOINTS
from vrimit_tui.learning.results import Result, scan
from vrimit_tui.tasks.registry import TASK_NAMES

PRESET_NAMES: tuple[str, ...] = ("paper", "strong")
"""``learning.train.PRESETS``, named here so the app need not import torch to offer them."""
AUGMENTED_STORE = "augmented.zarr"
STAGE1_CHECKPOINT = "stage1.pt"
"""What an augmentation job writes into its run folder."""
TRAIN_CHECKPOINT = "checkpoint.pt"
BEST_CHECKPOINT = "best.pt"
"""``learning.run``'s checkpoint names (not imported from there: it loads torch)."""


def _at_least(value: int, low: int, what: str) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise ConfigError(f"{what} must be a whole number >= {low}, got {value!r}")


def _check_common(task: str, store: Path, demos: int | None, preset: str, seed: int) -> None:
    if task not in TASK_NAMES:
        raise ConfigError(f"unknown task {task!r}; choose one of {', '.join(TASK_NAMES)}")
    if not Path(store).is_dir():
        raise ConfigError(f"no demo store at {store}: record demos first")
    if demos is not None:
        _at_least(demos, 1, "demos")
    if preset not in PRESET_NAMES:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {', '.join(PRESET_NAMES)}")
    _at_least(seed, 0, "seed")


def _demos_args(demos: int | None, include_failed: bool = False) -> list[str]:
    return ([] if demos is None else ["--demos", str(demos)]) + (["--include-failed"] if include_failed else [])


@dataclass(frozen=True)
class TrainSpec:
    """``vrimit train``: BC on the kept demos (+ an augmentation's pairs), evaluated every ``eval_every``."""

    kind: ClassVar[str] = "train"
    store: Path
    task: str
    demos: int | None = None
    """Train on the first this many kept demos (None: all)."""
    augmented: Path | None = None
    """A store of augmented pairs (an augmentation job's ``augmented.zarr``)."""
    preset: str = "paper"
    epochs: int = 2000
    eval_every: int = 250
    episodes: int = 20
    """Rollouts per evaluation."""
    test_episodes: int = 0
    """Held-out rollouts of ``best.pt`` at the end (0: none)."""
    seed: int = 0
    workers: int = 1
    """Evaluation processes: one leaves the other core to the engine on a 2-core machine."""
    include_failed: bool = False
    """Train on the kept demos that failed their task too."""

    def __post_init__(self) -> None:
        _check_common(self.task, self.store, self.demos, self.preset, self.seed)
        if self.augmented is not None and not Path(self.augmented).is_dir():
            raise ConfigError(f"no augmented store at {self.augmented}")
        _at_least(self.epochs, 1, "epochs")
        _at_least(self.eval_every, 0, "evaluate every")
        _at_least(self.episodes, 1, "episodes")
        _at_least(self.test_episodes, 0, "test episodes")
        _at_least(self.workers, 1, "workers")

    def command(self, run_dir: Path) -> list[str]:
        """The ``vrimit`` arguments of this job, writing its run into ``run_dir``."""
        argv = ["train", "--store", str(self.store), "--task", self.task,
                *_demos_args(self.demos, self.include_failed),
                "--preset", self.preset, "--epochs", str(self.epochs), "--eval-every", str(self.eval_every),
                "--episodes", str(self.episodes), "--test-episodes", str(self.test_episodes), "--seed", str(self.seed),
                "--workers", str(self.workers), "--out", str(run_dir)]
        if self.augmented is not None:
            argv += ["--augmented", str(self.augmented)]
        return argv

    def describe(self) -> str:
        demos = ("all demos" if self.demos is None else f"{self.demos} demos") + (
            " (failed too)" if self.include_failed else "")
        aug = " + augmented" if self.augmented is not None else ""
        return f"{demos}{aug}, {self.preset}, {self.epochs} epochs, eval {self.episodes} every {self.eval_every}"


@dataclass(frozen=True)
class AugmentSpec:
    """``vrimit augment``: stage 1 (BC + IBC on the demos) then ``per_state`` new pairs per demo state."""

    kind: ClassVar[str] = "augment"
    store: Path
    task: str
    demos: int | None = None
    per_state: int = 4
    stage1_epochs: int = 2000
    preset: str = "paper"
    seed: int = 0
    include_failed: bool = False
    """Augment the kept demos that failed their task too."""

    def __post_init__(self) -> None:
        _check_common(self.task, self.store, self.demos, self.preset, self.seed)
        _at_least(self.per_state, 1, "pairs per state")
        _at_least(self.stage1_epochs, 1, "stage-1 epochs")

    def command(self, run_dir: Path) -> list[str]:
        return ["augment", "--store", str(self.store), "--task", self.task,
                *_demos_args(self.demos, self.include_failed),
                "--per-state", str(self.per_state), "--preset", self.preset, "--epochs", str(self.stage1_epochs),
                "--seed", str(self.seed), "--out", str(run_dir / AUGMENTED_STORE),
                "--checkpoint", str(run_dir / STAGE1_CHECKPOINT), "--json"]

    def describe(self) -> str:
        demos = ("all demos" if self.demos is None else f"{self.demos} demos") + (
            " (failed too)" if self.include_failed else "")
        return f"{demos}, {self.per_state} per state, stage 1 {self.stage1_epochs} epochs ({self.preset})"


@dataclass(frozen=True)
class EvalSpec:
    """``vrimit eval``: closed-loop rollouts of a checkpoint on evaluation seeds."""

    kind: ClassVar[str] = "eval"
    policy: Path
    task: str
    episodes: int = 100
    seed: int = 0
    workers: int = 1

    def __post_init__(self) -> None:
        if self.task not in TASK_NAMES:
            raise ConfigError(f"unknown task {self.task!r}; choose one of {', '.join(TASK_NAMES)}")
        check_policy_spec(str(self.policy), CHECKPOINTS)
        _at_least(self.episodes, 1, "episodes")
        _at_least(self.seed, 0, "seed")
        _at_least(self.workers, 1, "workers")

    @property
    def store(self) -> None:
        return None

    def command(self, run_dir: Path | None = None) -> list[str]:
        return ["eval", "--policy", str(self.policy), "--task", self.task, "--episodes", str(self.episodes),
                "--seed", str(self.seed), "--workers", str(self.workers), "--json"]

    def describe(self) -> str:
        return f"{self.policy}, {self.episodes} episodes, seed {self.seed}"


JobSpec = TrainSpec | AugmentSpec | EvalSpec


@dataclass(frozen=True, slots=True)
class Checkpoint:
    """A policy an evaluation can roll out: a training run's best or latest checkpoint."""

    path: Path
    task: str | None
    label: str
    """``RUN best.pt (0.85 at epoch 1500)`` — what a picker lists."""


def find_checkpoints(roots: list[Path]) -> list[Checkpoint]:
    """The ``best.pt`` and ``checkpoint.pt`` of every training run under ``roots``, newest run first."""
    results, _problems = scan(roots)
    found = []
    for result in results:
        if result.kind != "train":
            continue
        for name in (BEST_CHECKPOINT, TRAIN_CHECKPOINT):
            path = result.path / name
            if path.is_file():
                found.append(Checkpoint(path, result.task, f"{result.name} {name}{_score(result, name)}"))
    return found


def _score(result: Result, name: str) -> str:
    curve = result.curves[0] if result.curves else None
    if curve is None or not curve.success:
        return ""
    if name == BEST_CHECKPOINT and curve.best is not None:
        epoch, success = curve.best
        return f" ({success:.2f} at epoch {epoch})"
    return f" ({curve.success[-1]:.2f} at epoch {curve.x[-1]})"
