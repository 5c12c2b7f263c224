"""The forms that start a job: train, augment, evaluate. Each returns a ``jobs.specs`` spec, or None.

Every field is prefilled with a default that works on the current store, so Enter alone starts a
sensible job; Tab moves between fields, a bad value is said in the form (the spec's own check),
Esc cancels. The evaluation form lists the checkpoints found on disk; typing one's number picks it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, Static

from vrimit_tui.errors import ConfigError
from vrimit_tui.jobs.specs import PRESET_NAMES, AugmentSpec, Checkpoint, EvalSpec, JobSpec, TrainSpec
from vrimit_tui.learning.data import DemoCounts
from vrimit_tui.ui.screens.dialogs import steady_cursors

MAX_LISTED_CHECKPOINTS = 9
RECOMMENDED_TEST_EPISODES = 100
"""Held-out rollouts the train form proposes, so the results screen shows a success rate with its interval."""
RECOMMENDED_PRESET = "strong"
"""What the train form proposes: on reach and pick-and-place it beats the paper's BC (docs/learning.md)."""
AUGMENTED_PRESET = "paper"
"""The preset proposed when the form proposes augmented pairs: strong's action chunks cannot use them."""


@dataclass(frozen=True, slots=True)
class Field:
    """One line of a form: its id, its label, its prefilled value and a hint after it."""

    name: str
    label: str
    value: str
    hint: str = ""


def _int(values: dict[str, str], name: str, what: str) -> int:
    text = values[name]
    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"{what} must be a whole number, got {text!r}") from None


def _optional_int(values: dict[str, str], name: str, what: str) -> int | None:
    return None if values[name] in ("", "all") else _int(values, name, what)


def _yes(values: dict[str, str], name: str, what: str) -> bool:
    text = values[name].lower()
    if text not in ("yes", "no", "y", "n"):
        raise ConfigError(f"{what} must be yes or no, got {values[name]!r}")
    return text.startswith("y")


def _demos_hint(counts: DemoCounts | None, include_failed: bool) -> str:
    if counts is None:
        return "the first N kept, or all"
    hint = counts.describe(include_failed)
    if counts.failed and not include_failed:
        hint += "; include failed: yes takes them"
    return hint


class _DemoFilter:
    """The demos field's hint and the refusal of a form that trains on demos: both follow the
    'include failed' field, so the form always says what the job will use."""

    def __init__(self, task: str, counts: DemoCounts | None) -> None:
        self.task, self.counts = task, counts

    def fields(self) -> tuple[Field, Field]:
        return (Field("demos", "demos", "all", _demos_hint(self.counts, False)),
                Field("include_failed", "include failed", "no", "yes: train on the failed demos too"))

    def check(self, values: dict[str, str]) -> bool:
        """``include_failed``; ConfigError naming the reason when no demo would be used."""
        include = _yes(values, "include_failed", "include failed")
        refusal = None if self.counts is None else self.counts.refusal(self.task, include)
        if refusal is not None:
            raise ConfigError(refusal)
        return include


class JobForm(ModalScreen[JobSpec | None]):
    """A form of ``fields``; ``build(values)`` makes the spec (raising ConfigError for a bad value)."""

    SCREEN_NAME: ClassVar[str] = ""
    TITLE_TEXT: ClassVar[str] = ""
    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, fields: list[Field], build: Callable[[dict[str, str]], JobSpec], note: str = "") -> None:
        super().__init__()
        self.fields = fields
        self.build = build
        self.note = note

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog job-form"):
            yield Label(self.TITLE_TEXT, classes="dialog-title")
            yield from self.compose_extra()
            for f in self.fields:
                with Horizontal(classes="form-row"):
                    yield Label(f.label, classes="form-label")
                    yield Input(f.value, id=f.name, compact=True, classes="form-input")
                    if f.hint:
                        yield Label(f.hint, id=f"{f.name}-hint", classes="form-hint")
            if self.note:
                yield Static(self.note, classes="form-note")
            yield Static("", id="error", classes="form-error")
            yield Static("[dim]Enter starts · Tab moves · Esc cancels[/dim]")

    def compose_extra(self) -> ComposeResult:
        """Widgets above the fields (the evaluation's checkpoint list)."""
        yield from ()

    def on_mount(self) -> None:
        steady_cursors(self)

    def values(self) -> dict[str, str]:
        return {f.name: self.query_one(f"#{f.name}", Input).value.strip() for f in self.fields}

    @on(Input.Submitted)
    def _submit(self) -> None:
        try:
            spec = self.build(self.values())
        except ConfigError as exc:
            self.query_one("#error", Static).update(exc.message)
            return
        self.dismiss(spec)

    @on(Input.Changed, "#include_failed")
    def _filter_changed(self, event: Input.Changed) -> None:
        demo_filter = getattr(self, "demo_filter", None)
        if demo_filter is None:
            return
        include = event.value.strip().lower().startswith("y")
        self.query_one("#demos-hint", Label).update(_demos_hint(demo_filter.counts, include))

    def action_cancel(self) -> None:
        self.dismiss(None)


class TrainForm(JobForm):
    """``vrimit train`` on the session's store and task."""

    SCREEN_NAME = "train-form"
    TITLE_TEXT = "Train a BC policy (a job of its own: it keeps running if the app exits)"

    def __init__(self, task: str, store: Path, counts: DemoCounts | None, augmented: Path | None = None) -> None:
        d = TrainSpec.__dataclass_fields__
        self.demo_filter = _DemoFilter(task, counts)
        demos, include_failed = self.demo_filter.fields()
        fields = [
            Field("task", "task", task),
            Field("store", "demo store", str(store)),
            demos,
            # Augment, then train: the newest finished augmentation of the task is proposed; emptied, pure BC.
            Field("augmented", "augmented store", "" if augmented is None else str(augmented), "empty: pure BC"),
            # strong's action chunks need each pair's episode, which augmented pairs lack: with them, paper.
            Field("preset", "preset", RECOMMENDED_PRESET if augmented is None else AUGMENTED_PRESET,
                  "strong (recommended) / paper (the paper's BC; takes augmented pairs)"),
            Field("epochs", "epochs", str(d["epochs"].default)),
            Field("eval_every", "evaluate every", str(d["eval_every"].default), "epochs (0: never)"),
            Field("episodes", "rollouts", str(d["episodes"].default), "per evaluation"),
            Field("test_episodes", "held-out test", str(RECOMMENDED_TEST_EPISODES), "rollouts of best.pt at the end"),
            Field("seed", "seed", str(d["seed"].default)),
            Field("workers", "workers", str(d["workers"].default), "evaluation processes"),
            include_failed,
        ]
        super().__init__(fields, self._spec)

    def _spec(self, v: dict[str, str]) -> TrainSpec:
        include_failed = self.demo_filter.check(v)
        return TrainSpec(store=Path(v["store"]), task=v["task"], demos=_optional_int(v, "demos", "demos"),
                         include_failed=include_failed,
                         augmented=Path(v["augmented"]) if v["augmented"] else None, preset=v["preset"],
                         epochs=_int(v, "epochs", "epochs"), eval_every=_int(v, "eval_every", "evaluate every"),
                         episodes=_int(v, "episodes", "rollouts"),
                         test_episodes=_int(v, "test_episodes", "held-out test"), seed=_int(v, "seed", "seed"),
                         workers=_int(v, "workers", "workers"))


class AugmentForm(JobForm):
    """``vrimit augment`` on the session's store and task."""

    SCREEN_NAME = "augment-form"
    TITLE_TEXT = "Augment the demos: BC + IBC (stage 1), then new state-action pairs (stage 2)"

    def __init__(self, task: str, store: Path, counts: DemoCounts | None) -> None:
        d = AugmentSpec.__dataclass_fields__
        self.demo_filter = _DemoFilter(task, counts)
        demos, include_failed = self.demo_filter.fields()
        fields = [
            Field("task", "task", task),
            Field("store", "demo store", str(store)),
            demos,
            Field("per_state", "pairs per state", str(d["per_state"].default)),
            Field("stage1_epochs", "stage-1 epochs", str(d["stage1_epochs"].default)),
            Field("preset", "preset", d["preset"].default, " / ".join(PRESET_NAMES)),
            Field("seed", "seed", str(d["seed"].default)),
            include_failed,
        ]
        super().__init__(fields, self._spec, note="The pairs go into the job's own augmented.zarr; train on them "
                                                  "with the train form's augmented store.")

    def _spec(self, v: dict[str, str]) -> AugmentSpec:
        include_failed = self.demo_filter.check(v)
        return AugmentSpec(store=Path(v["store"]), task=v["task"], demos=_optional_int(v, "demos", "demos"),
                           include_failed=include_failed,
                           per_state=_int(v, "per_state", "pairs per state"),
                           stage1_epochs=_int(v, "stage1_epochs", "stage-1 epochs"), preset=v["preset"],
                           seed=_int(v, "seed", "seed"))


class EvalForm(JobForm):
    """``vrimit eval`` of a checkpoint found on disk (or any path, or ``expert``/``random``)."""

    SCREEN_NAME = "eval-form"
    TITLE_TEXT = "Evaluate a policy: closed-loop rollouts on evaluation seeds"

    def __init__(self, task: str, checkpoints: list[Checkpoint]) -> None:
        self.checkpoints = checkpoints[:MAX_LISTED_CHECKPOINTS]
        first = self.checkpoints[0] if self.checkpoints else None
        d = EvalSpec.__dataclass_fields__
        fields = [
            Field("policy", "policy", str(first.path) if first else "expert", "a path, or the number of one above"),
            Field("task", "task", (first.task or task) if first else task),
            Field("episodes", "rollouts", str(d["episodes"].default)),
            Field("seed", "seed", str(d["seed"].default), "evaluation seeds 1000000 + seed + i"),
            Field("workers", "workers", str(d["workers"].default)),
        ]
        super().__init__(fields, self._spec)

    def compose_extra(self) -> ComposeResult:
        if not self.checkpoints:
            yield Static("[dim]no training run with a checkpoint under the runs folder yet[/dim]")
            return
        lines = [f"[b]{k + 1}[/b] {c.label}" for k, c in enumerate(self.checkpoints)]
        yield Static("\n".join(lines), id="checkpoints", classes="form-list")

    def _spec(self, v: dict[str, str]) -> EvalSpec:
        policy, task = v["policy"], v["task"]
        if policy.isdigit() and 1 <= int(policy) <= len(self.checkpoints):
            chosen = self.checkpoints[int(policy) - 1]
            policy, task = str(chosen.path), chosen.task or task
        return EvalSpec(policy=Path(policy), task=task, episodes=_int(v, "episodes", "rollouts"),
                        seed=_int(v, "seed", "seed"), workers=_int(v, "workers", "workers"))
