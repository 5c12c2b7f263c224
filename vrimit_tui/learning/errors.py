"""Errors of the learning layer, each with a message a user can act on."""

from __future__ import annotations

from vrimit_tui.errors import VrimitError


class CheckpointError(VrimitError):
    """A checkpoint is missing, unreadable, of another format or does not fit what it is used for."""

    title = "Checkpoint error"


class DataError(VrimitError):
    """The demos to learn from are missing, too few, or do not fit the model."""

    title = "Training data error"
