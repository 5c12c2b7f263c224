"""The engine process's protocol: typed commands from a client, replies and errors as their own class.

A client sends one command dataclass and gets one reply; the engine looks each command's handler
up in one table (``engine/process.py``). An error crosses the pipe as its class's import path,
message and attributes, and is rebuilt on the other side as that class (every ``VrimitError``
subclass, ``StoreLockedError`` or ``PortInUseError`` included), so a client catches what was raised.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import Any

from vrimit_tui.engine.writer import SaveOutcome
from vrimit_tui.errors import ConfigError, VrimitError


@dataclass(frozen=True, slots=True)
class Engage:
    """Engage the clutch at the next tick the hand is tracked."""


@dataclass(frozen=True, slots=True)
class Release:
    """Release the clutch; the arm holds its command."""


@dataclass(frozen=True, slots=True)
class ResetArm:
    """Put the arm at HOME now (a teleport), clutch released."""


@dataclass(frozen=True, slots=True)
class Home:
    """Release the clutch and drive the arm smoothly back to HOME."""


@dataclass(frozen=True, slots=True)
class Summary:
    """Reply: the engine's headless summary (``Engine.summary()``)."""


@dataclass(frozen=True, slots=True)
class ResetEpisode:
    """Set the task's scene for ``seed``, arm at HOME."""

    seed: int = 0


@dataclass(frozen=True, slots=True)
class RecordStart:
    """Start recording; ``store`` is where the engine saves the episode by itself if it must stop."""

    operator: str = ""
    source: str = "operator"
    store: str | None = None


@dataclass(frozen=True, slots=True)
class RecordStop:
    """Stop recording (the episode stays in memory). Reply: its pair count."""


@dataclass(frozen=True, slots=True)
class Discard:
    """Throw the episode in memory away."""


@dataclass(frozen=True, slots=True)
class Save:
    """Hand the episode in memory to the engine's writer. Reply: the save's ticket, at once; its
    ``SaveOutcome`` comes through ``SaveOutcomes`` when the store has it (or failed)."""

    store: str
    success: bool | None = None
    label: str = ""


@dataclass(frozen=True, slots=True)
class SaveOutcomes:
    """Reply: the saves that ended since the last ask (``writer.SaveOutcome``, each reported once)."""


@dataclass(frozen=True, slots=True)
class Stop:
    """Stop the loop (an episode in memory, or one whose save failed, is saved first, ``interrupted``)."""


Command = (Engage | Release | ResetArm | Home | Summary | ResetEpisode | RecordStart | RecordStop | Discard | Save
           | SaveOutcomes | Stop)
COMMANDS: dict[str, type[Command]] = {
    "engage": Engage, "release": Release, "reset": ResetArm, "home": Home, "summary": Summary,
    "reset_episode": ResetEpisode, "record_start": RecordStart, "record_stop": RecordStop, "discard": Discard,
    "save": Save, "save_outcomes": SaveOutcomes, "stop": Stop,
}
"""Each command's name, for clients that name commands by string (``EngineProcess.command``)."""


def command_named(name: str, **kwargs: Any) -> Command:
    """The command ``name`` with ``kwargs`` as its fields; ConfigError for an unknown name or field."""
    cls = COMMANDS.get(name)
    if cls is None:
        raise ConfigError(f"unknown engine command {name!r}; known: {', '.join(COMMANDS)}")
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = set(kwargs) - fields
    if unknown:
        raise ConfigError(f"engine command {name!r} takes {', '.join(sorted(fields)) or 'no arguments'}, "
                          f"not {', '.join(sorted(unknown))}")
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"engine command {name!r}: {exc}") from None


def encode_error(exc: VrimitError) -> tuple[str, str, dict[str, Any]]:
    """What crosses the pipe for ``exc``: its class's import path, its message, its own attributes."""
    cls = type(exc)
    return f"{cls.__module__}:{cls.__qualname__}", exc.message, dict(vars(exc))


def decode_error(path: str, message: str, attrs: dict[str, Any] | None = None) -> VrimitError:
    """The error ``encode_error`` described, as its own class (a plain VrimitError if that class is not
    a vrimit error this side can import)."""
    module, _, name = path.partition(":")
    cls: Any = None
    if module.startswith("vrimit_tui."):
        try:
            cls = getattr(importlib.import_module(module), name, None)
        except ImportError:
            cls = None
    if not (isinstance(cls, type) and issubclass(cls, VrimitError)):
        return VrimitError(message)
    exc = cls.__new__(cls)
    Exception.__init__(exc, message)
    exc.__dict__.update(attrs or {})
    exc.message = message
    return exc


def outcome_to_wire(outcome: SaveOutcome) -> tuple[int, str | None, tuple[str, str, dict[str, Any]] | None, int, int]:
    """A ``SaveOutcome`` as plain values (its error encoded), for the pipe."""
    error = encode_error(outcome.error) if outcome.error is not None else None
    return outcome.ticket, outcome.episode_id, error, outcome.pairs, outcome.ticks


def outcome_from_wire(wire: tuple[int, str | None, tuple[str, str, dict[str, Any]] | None, int, int]) -> SaveOutcome:
    ticket, episode_id, error, pairs, ticks = wire
    return SaveOutcome(ticket, episode_id, decode_error(*error) if error is not None else None, pairs, ticks)
