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
