"""Import pybullet without its build banner, which the C extension prints on stderr at import.

An operator's terminal and a headless run's stderr should only show what vrimit has to say.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType


def pybullet_module() -> ModuleType:
    """The ``pybullet`` module; the first import runs with file descriptor 2 pointed at /dev/null."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


class _LazyPybullet:
    """``pybullet`` imported at first use (a module naming it at import would load the C extension into every
    command that only parses its arguments); each name is looked up once, then read as a plain attribute."""

    def __getattr__(self, name: str) -> object:
        value = getattr(pybullet_module(), name)
        setattr(self, name, value)
        return value


pb = _LazyPybullet()
"""Stands for the ``pybullet`` module in code that runs the simulation."""
