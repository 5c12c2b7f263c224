"""One error hierarchy: every error a user can cause carries a message they can act on.

The CLI prints ``VrimitError`` to stderr without a traceback and exits with ``exit_status``;
the UI shows it as a notification.
"""

from __future__ import annotations


class VrimitError(Exception):
    """Base of every error vrimit raises on purpose."""

    exit_status = 1
    title = "vrimit error"

    def __init__(self, message: str, *, title: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        if title is not None:
            self.title = title


class ConfigError(VrimitError):
    """A bad command-line or configuration value (exit status 2, like argparse)."""

    exit_status = 2
    title = "Invalid configuration"


class PortInUseError(ConfigError):
    """The port the receiver should listen on is taken (another receiver runs, or the OS has not let it go)."""

    title = "Port in use"


class RobotError(VrimitError):
    """The robot model or simulator could not be loaded or driven."""

    title = "Robot error"


class StoreError(VrimitError):
    """The demo store is missing, locked, corrupt or not a vrimit store."""

    title = "Demo store error"
