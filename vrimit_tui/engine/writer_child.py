"""The writer process: saves the episodes the engine ships it, one at a time, and answers each.

Started by ``engine/writer.py`` (``python -m vrimit_tui.engine.writer_child``) with its stdin and
stdout as the two ends of a pipe. Per save it reads a header and the episode's buffers (``pack``),
opens the store for just this save, appends the episode, and answers ``("ok", episode_id)`` or
``("error", encoded error)``. It exits when the engine closes the pipe, after the save it is in;
it is killed with the engine (``PR_SET_PDEATHSIG``), so a killed engine's save is cut like any
killed save (the store keeps every committed episode) and no orphan keeps the store locked.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from multiprocessing.connection import Connection

from vrimit_tui.engine.protocol import encode_error
from vrimit_tui.engine.realtime import lower_priority
from vrimit_tui.engine.writer import WRITER_NICE, unpack
from vrimit_tui.errors import StoreError, VrimitError

_PR_SET_PDEATHSIG = 1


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
            episode = unpack(header, blocks).episode()
            with DemoStore.open(header["store"], writable=True, create=True) as store:
                answer = ("ok", store.append_episode(episode))
        except VrimitError as exc:
            answer = ("error", encode_error(exc))
        except Exception as exc:  # a bug or an OS error the store did not wrap: the episode stays held
            answer = ("error", encode_error(StoreError(f"the save failed: {type(exc).__name__}: {exc}")))
        try:
            answers.send(answer)
        except OSError:
            return


if __name__ == "__main__":
    main()
    sys.exit(0)
