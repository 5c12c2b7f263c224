"""The writer process: saves the episodes the engine ships it, one at a time, and answers each.

Started by ``engine/writer.py`` (``python -m vrimit_tui.engine.writer_child``) with its stdin and
stdout as the two ends of a pipe. Per save it reads a header and the episode's buffers (``pack``),
opens the store for just this save, appends the episode unless the store already holds that
recording (``DemoStore.append_once``: a save retried after an unanswered commit), and answers
``("ok", episode_id)`` or ``("error", encoded error)``. A header with ``find`` asks only whether the
store holds a recording (``("ok", id)`` or ``("ok", None)``): the question a restarted writer answers
when the last one died before saying how its save ended. It exits when the engine closes the pipe,
after the save it is in; it is killed with the engine (``PR_SET_PDEATHSIG``), so a killed engine's
save is cut like any killed save (the store keeps every committed episode) and no orphan keeps the
store locked.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vrimit_tui.engine.protocol import encode_error
from vrimit_tui.engine.realtime import lower_priority
from vrimit_tui.engine.writer import WRITER_NICE, unpack
from vrimit_tui.errors import StoreError, VrimitError
from vrimit_tui.store.episode import RecordingKey

if TYPE_CHECKING:
    from vrimit_tui.store.store import DemoStore

_PR_SET_PDEATHSIG = 1
STOP_AFTER_COMMIT_ENV = "VRIMIT_WRITER_STOP_AFTER_COMMIT"
"""Fault injection for the tests: set, the writer stops itself (SIGSTOP) right after a save's commit and
before its answer, so a test can kill it at exactly that moment."""


def main() -> None:
    # It never outlives the engine: a save cut by the engine's death is one the store's commit
    # protocol already survives (as a save inside a killed engine did), and no orphan holds the lock.
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if len(sys.argv) > 1 and os.getppid() != int(sys.argv[1]):
        return  # the engine died before the line above ran
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the engine decides when its writer stops
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a terminated engine lets its saves end first
    source = Connection(os.dup(0), writable=False)
    answers = Connection(os.dup(1), readable=False)
    os.dup2(2, 1)  # anything printed goes where the engine's stderr goes, never into the answers
    from vrimit_tui.store.store import DemoStore

    # Imported at normal priority (the engine is still starting); from now on it yields to the loop.
    lower_priority(nice=WRITER_NICE)

    while True:
        try:
            header = source.recv()
            blocks = [source.recv_bytes() for _ in header["arrays"]]
        except (EOFError, OSError):
            return
        try:
            answer = ("ok", _find(DemoStore, header) if header.get("find") else _save(DemoStore, header, blocks))
        except VrimitError as exc:
            answer = ("error", encode_error(exc))
        except Exception as exc:  # a bug or an OS error the store did not wrap: the episode stays held
            answer = ("error", encode_error(StoreError(f"the save failed: {type(exc).__name__}: {exc}")))
        try:
            answers.send(answer)
        except OSError:
            return


def _save(store_class: type[DemoStore], header: dict[str, Any], blocks: list[bytes]) -> str:
    episode = unpack(header, blocks).episode()
    with store_class.open(header["store"], writable=True, create=True) as store:
        episode_id = store.append_once(episode)
        if os.environ.get(STOP_AFTER_COMMIT_ENV):
            os.kill(os.getpid(), signal.SIGSTOP)
    return episode_id


def _find(store_class: type[DemoStore], header: dict[str, Any]) -> str | None:
    if not Path(header["store"]).exists():
        return None
    with store_class.open(header["store"]) as store:
        return store.saved_as(RecordingKey(*header["find"]))


if __name__ == "__main__":
    main()
    sys.exit(0)
