"""Finished and running learning results on disk, read back as plain success-vs-training curves.

This is the contract the TUI's evaluation screen reads and ``vrimit results`` prints. Results
live in folders under a runs root (``paths.runs_root()``: ``$VRIMIT_RUNS``, else ``./runs``): ``vrimit bench fig4``
writes ``fig4.json`` and ``fig4.png`` into its folder, ``vrimit train`` writes ``run.json`` and
``metrics.jsonl`` into its own. A folder that is half written or malformed is reported as a
``Problem`` with its reason; reading never raises for what is on disk.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FIG4_JSON = "fig4.json"
FIG4_PNG = "fig4.png"
RUN_JSON = "run.json"
METRICS_JSONL = "metrics.jsonl"
"""The files of a result folder; the writers (``learning.run``, ``learning.fig4``) take the names from here."""
FIG4_LABELS = {"bc": "pure BC", "bc_aug": "BC + augmentation", "bc_equal_steps": "pure BC, equal steps"}
BEST_NOTE = ("best is selection-biased: the highest of several evaluations on the same seeds, the ones that "
             "picked it; quote the held-out test (or the final point)")
"""What a curve's ``best`` is worth: ``vrimit results`` and the results screen show it wherever ``best`` is shown."""
HELD_OUT_NOTE = ("held-out: the checkpoint each run's best evaluation picked (best.pt), rolled out on seeds no "
                 "evaluation used; for Figure 4 the mean over its training seeds")
"""What a curve's ``held_out`` is, shown beside ``BEST_NOTE``."""


@dataclass(frozen=True)
class Curve:
    """Success rate against training progress; ``low``/``high`` are the 95 % Wilson bounds of a single run
    (empty for a mean over seeds)."""

    label: str
    x_name: str
    """``epoch`` or ``gradient steps``."""
    x: tuple[int, ...]
    success: tuple[float, ...]
    low: tuple[float, ...] = ()
    high: tuple[float, ...] = ()
    held_out: float | None = None
    """Success of the chosen checkpoint (the best evaluation's) on held-out seeds, if it was tested."""

    @property
    def final(self) -> float | None:
        return self.success[-1] if self.success else None

    @property
    def best(self) -> tuple[int, float] | None:
        """(x, success) of the best point, the earliest on a tie: selection-biased (``BEST_NOTE``)."""
        if not self.success:
            return None
        i = max(range(len(self.success)), key=lambda k: (self.success[k], -k))
        return self.x[i], self.success[i]

    def first_reaching(self, threshold: float) -> int | None:
        """The first x at which success reached ``threshold``, else None."""
        return next((x for x, s in zip(self.x, self.success, strict=True) if s >= threshold), None)

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "x_name": self.x_name, "x": list(self.x), "success": list(self.success),
                "low": list(self.low), "high": list(self.high), "final": self.final,
                "best": list(self.best) if self.best else None, "best_selection_biased": True,
                "held_out": self.held_out}


@dataclass(frozen=True)
class Result:
    """One result folder: a Figure 4 bench or a training run."""

    kind: str
    """``fig4`` or ``train``."""
    name: str
    path: Path
    task: str | None
    title: str
    curves: tuple[Curve, ...]
    plot: Path | None = None
    threshold: float = 0.9
    facts: dict[str, Any] = field(default_factory=dict)
    """A few settings worth showing beside the curves (demos, seeds, episodes per evaluation, …)."""

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "path": str(self.path), "task": self.task, "title": self.title,
                "plot": str(self.plot) if self.plot else None, "threshold": self.threshold, "facts": self.facts,
                "curves": [c.to_dict() for c in self.curves]}


@dataclass(frozen=True)
class Problem:
    """A result folder that could not be read, and why."""

    path: Path
    reason: str


class ResultError(ValueError):
    """A result file is malformed; ``scan`` turns it into a ``Problem``."""


_GARBLED = (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError)
"""What reading values out of a parsed JSON document of the wrong shape raises."""


def _parse(text: str) -> Any:
    try:
        return json.loads(text)
    except RecursionError:  # nested deeper than the parser goes
        raise ValueError("nested too deeply") from None


def _read_json(path: Path) -> Any:
    try:
        return _parse(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ResultError(f"{path.name}: {exc}") from None


def _curve(label: str, x_name: str, x: Any, success: Any, low: Any = (), high: Any = (),
           held_out: float | None = None) -> Curve:
    """A Curve from JSON values, its series of equal lengths (ResultError otherwise)."""
    curve = Curve(label, x_name, tuple(int(v) for v in x), tuple(float(v) for v in success),
                  tuple(float(v) for v in low), tuple(float(v) for v in high), held_out=held_out)
    if len(curve.x) != len(curve.success) or any(len(b) not in (0, len(curve.x)) for b in (curve.low, curve.high)):
        raise ResultError(f"{label}: its series differ in length")
    return curve


def read_metrics(folder: Path) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """A run's evaluation records (one per epoch, the last if repeated, in epoch order) and its held-out
    test record, from ``metrics.jsonl`` (none yet: no records). A torn last line, left by a run killed
    mid-write, is skipped; anything else malformed is a ``ResultError``."""
    path = folder / METRICS_JSONL
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return [], None
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultError(f"{METRICS_JSONL}: {exc}") from None
    by_epoch: dict[int, dict[str, Any]] = {}
    test: dict[str, Any] | None = None
    for number, line in enumerate(lines, 1):
        try:
            record = _parse(line)
            if record.get("event") == "eval":
                by_epoch[int(record["epoch"])] = record
            elif record.get("event") == "test":
                test = record
        except _GARBLED:
            if number != len(lines):
                raise ResultError(f"{METRICS_JSONL} line {number} is not a metrics record") from None
    return [by_epoch[e] for e in sorted(by_epoch)], test


def read_losses(folder: Path) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """(epochs, mean training loss) of a run's ``train`` records in ``metrics.jsonl``, as written (a resumed
    run's continue where it stopped); unreadable or torn lines are skipped (the loss is only shown)."""
    try:
        lines = (folder / METRICS_JSONL).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return (), ()
    epochs: list[int] = []
    losses: list[float] = []
    for line in lines:
        try:
            record = _parse(line)
            if record.get("event") != "train":
                continue
            epoch, loss = int(record["epoch"]), float(record["loss"])
        except _GARBLED:
            continue
        epochs.append(epoch)
        losses.append(loss)
    return tuple(epochs), tuple(losses)


def fig4_seed_curves(folder: Path) -> tuple[Curve, ...]:
    """Every single run of a Figure 4 bench (one per number of demos, seed and condition), with its Wilson
    bounds, labelled like the mean curves plus ``seed N``: what the means of ``load_fig4`` average.
    ``ResultError`` if ``fig4.json`` is malformed."""
    data = _read_json(folder / FIG4_JSON)
    curves = []
    try:
        for cell in data.get("cells", ()):
            for cond in FIG4_LABELS:
                if cond not in cell:
                    continue
                points = cell[cond]["curve"]
                label = f"{FIG4_LABELS[cond]}, {int(cell['demos'])} demos, seed {int(cell['seed'])}"
                series = ([p["success_rate"] for p in points], [p["wilson_95"][0] for p in points],
                          [p["wilson_95"][1] for p in points])
                if cond != "bc_equal_steps":
                    curves.append(_curve(label, "epoch", [p["epoch"] for p in points], *series))
                if cond != "bc":
                    curves.append(_curve(label, "gradient steps", [p["steps"] for p in points], *series))
    except _GARBLED as exc:
        raise ResultError(f"{FIG4_JSON} has a cell without {exc}") from None
    return tuple(curves)


def load_fig4(folder: Path) -> Result:
    """The mean curves of every condition and number of demos of a ``vrimit bench fig4`` folder."""
    data = _read_json(folder / FIG4_JSON)
    try:
        config, summary = data["config"], data["summary"]
        curves = []
        for n, conditions in summary.items():
            for cond, s in conditions.items():
                label = f"{FIG4_LABELS.get(cond, cond)}, {n} demos"
                held_out = None if s.get("held_out_mean_success") is None else float(s["held_out_mean_success"])
                if cond == "bc_equal_steps":
                    curves.append(_curve(label, "gradient steps", s["steps"], s["mean_success"], held_out=held_out))
                else:
                    curves.append(_curve(label, "epoch", s["epochs"], s["mean_success"], held_out=held_out))
                if cond == "bc_aug" and "bc_equal_steps" in conditions:
                    curves.append(_curve(label, "gradient steps", s["steps"], s["mean_success"], held_out=held_out))
        facts = {"demos": list(config["demos"]), "seeds": list(config["seeds"]), "epochs": config["epochs"],
                 "episodes": config["episodes"], "per_state": config["per_state"]}
        if data.get("complete") is False:
            facts["cells_done"] = f"{data['cells_done']}/{data['cells_planned']}"
        threshold = float(config.get("threshold", 0.9))
        task = str(config["task"])
    except ResultError as exc:
        raise ResultError(f"{FIG4_JSON}: {exc}") from None
    except _GARBLED as exc:
        raise ResultError(f"{FIG4_JSON} lacks or garbles {exc}") from None
    png = folder / FIG4_PNG
    return Result("fig4", folder.name, folder, task, f"Figure 4 on {task}", tuple(curves),
                  png if png.exists() else None, threshold, facts)


def load_train(folder: Path) -> Result:
    """The evaluation curve of a ``vrimit train`` folder (one run, with Wilson bounds)."""
    meta = _read_json(folder / RUN_JSON) if (folder / RUN_JSON).exists() else {}
    if not isinstance(meta, dict):
        raise ResultError(f"{RUN_JSON} is not a JSON object")
    evals, test = read_metrics(folder)
    try:
        held_out = None if test is None else {
            "epoch": int(test["epoch"]), "success_rate": float(test["success_rate"]),
            "episodes": int(test["episodes"]), "wilson_95": list(test["wilson_95"])}
        if held_out is not None and "seeds" in test:
            held_out["seeds"] = [int(v) for v in test["seeds"]]
        curve = _curve("success", "epoch", [e["epoch"] for e in evals], [e["success_rate"] for e in evals],
                       [e["wilson_95"][0] for e in evals], [e["wilson_95"][1] for e in evals],
                       held_out=None if held_out is None else held_out["success_rate"])
    except _GARBLED as exc:
        raise ResultError(f"{METRICS_JSONL} holds an evaluation without {exc}") from None
    task = meta.get("task") if isinstance(meta.get("task"), str) else None
    facts = {k: meta[k] for k in ("demos", "demo_pairs", "augmented_pairs", "episodes", "epochs", "preset")
             if meta.get(k) is not None}
    train = meta.get("train")
    if isinstance(train, dict):
        try:
            facts["model"] = _describe_training(train)
        except _GARBLED as exc:
            raise ResultError(f"{RUN_JSON} garbles its training settings ({exc})") from None
    if held_out is not None:
        facts["held_out_test"] = held_out
    return Result("train", folder.name, folder, task, f"vrimit train on {task or 'an unknown task'}", (curve,),
                  facts=facts)


def _describe_training(train: dict[str, Any]) -> str:
    """One line of the settings that tell runs apart, e.g. ``MLP 256-256, ensemble of 5, delta, chunk 5/3``."""
    parts = ["MLP " + "-".join(str(w) for w in train.get("hidden", ())),
             f"ensemble of {train['members']}" if train.get("members", 1) > 1 else "", train.get("parametrisation", "")]
    if train.get("features", "none") != "none":
        parts.append(f"features {train['features']}")
    if train.get("state_noise_rad"):
        parts.append(f"noise {train['state_noise_rad']:g} rad")
    if train.get("chunk", 1) > 1:
        parts.append(f"chunk {train['chunk']}/{train.get('chunk_exec') or train['chunk']}")
    if train.get("gripper", "mean") != "mean":
        parts.append(f"gripper {train['gripper']}")
    return ", ".join(p for p in parts if p)


def load(folder: Path) -> Result | None:
    """The result in ``folder``, None if it holds none; ``ResultError`` with the reason if malformed."""
    if (folder / FIG4_JSON).is_file():
        return load_fig4(folder)
    if (folder / METRICS_JSONL).is_file():
        return load_train(folder)
    return None


def scan(roots: Iterable[Path]) -> tuple[list[Result], list[Problem]]:
    """Every result folder directly under each root, newest first, and the ones that could not be read."""
    found: list[tuple[float, Result]] = []
    problems: list[Problem] = []
    for root in roots:
        try:
            folders = [p for p in Path(root).iterdir() if p.is_dir()]
        except OSError:
            continue
        for folder in folders:
            try:
                result = load(folder)
            except ResultError as exc:
                problems.append(Problem(folder, str(exc)))
                continue
            if result is not None:
                try:
                    found.append((folder.stat().st_mtime, result))
                except OSError:
                    continue  # removed meanwhile
    found.sort(key=lambda item: (-item[0], item[1].name))
    return [r for _, r in found], problems
