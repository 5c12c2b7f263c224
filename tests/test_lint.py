"""The tree is ruff clean, and the core never imports the UI toolkit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_clean() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "vrimit_tui", "tests"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_core_imports_without_textual() -> None:
    """Importing every core module must not pull in Textual: the engine runs headless."""
    code = (
        "import importlib, pkgutil, sys, vrimit_tui\n"
        "for m in pkgutil.walk_packages(vrimit_tui.__path__, 'vrimit_tui.'):\n"
        "    if not m.name.startswith('vrimit_tui.ui') and not m.name.endswith('__main__'):\n"
        "        importlib.import_module(m.name)\n"
        "bad = sorted(n for n in sys.modules if n == 'textual' or n.startswith('textual.'))\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
