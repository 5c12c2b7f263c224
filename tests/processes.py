"""Starting the real ``vrimit`` in a child process for a test that signals it as a terminal would."""

from __future__ import annotations

import signal


def sigint_at_default() -> None:
    """``preexec_fn``: SIGINT at its default in the child whatever the parent does with it, so Ctrl-C reaches
    the child's own handler even when the suite runs as a background job (which ignores SIGINT, and a child
    inherits an ignored signal through exec)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
