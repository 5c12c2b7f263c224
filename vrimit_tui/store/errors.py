"""Errors of the demo store and the recorder, each with a message an operator can act on."""

from __future__ import annotations

from vrimit_tui.errors import StoreError, VrimitError


class StoreLockedError(StoreError):
    """Another process holds the store's writer lock."""

    title = "Demo store is busy"


class StoreGoneError(StoreError):
    """The store directory a writer holds was deleted or moved away; nothing is written any more."""

    title = "Demo store is gone"


class StoreCorruptError(StoreError):
    """The store's files contradict each other or cannot be parsed; nothing is changed."""

    title = "Demo store is damaged"


class EpisodeDamagedError(StoreCorruptError):
    """An episode's rows do not read back as saved: a chunk fails to decode, is missing or holds other values."""

    title = "Demo episode is damaged"

    def __init__(self, message: str, *, episode_id: str, array: str, title: str | None = None) -> None:
        super().__init__(message, title=title)
        self.episode_id = episode_id
        self.array = array


class ForeignEpisodesError(StoreError):
    """Another tool appended whole episodes to the store (``meta/episode_ends`` lists more than the commit)."""

    title = "Episodes written by another tool"


class ForeignDirectoryError(StoreError):
    """The path exists but is not a vrimit demo store; it is never written to."""

    title = "Not a demo store"


class SchemaMismatchError(StoreError):
    """An episode's state or action fields differ from the ones the store holds."""

    title = "Episode does not fit this store"


class UnknownEpisodeError(StoreError):
    """No episode with the given id."""

    title = "No such episode"


class EpisodeError(StoreError):
    """An episode's arrays are malformed (shape, dtype, NaN, out of range); it was not saved."""

    title = "Episode rejected"


class UnfinishedSaveError(StoreError):
    """A complete but uncommitted save from a crashed writer waits to be recovered or discarded."""

    title = "Unfinished save found"


class RecorderError(VrimitError):
    """A recorder command that does not fit its state (save with nothing recorded, ...)."""

    title = "Recorder error"
