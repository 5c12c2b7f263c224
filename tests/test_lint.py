"""The tree is ruff clean, and the core never imports the UI toolkit."""

from __future__ import annotations

import os
import shutil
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


# Imports every module of PACKAGE except the UI package PACKAGE.ui (by name, without importing it: walking
# a package imports it) and prints, one per line, each module after whose import Textual was loaded.
_FIND_TEXTUAL_IMPORTERS = """
import importlib, pkgutil, sys
package, ui = sys.argv[1], sys.argv[1] + ".ui"

def walk(name):
    module = importlib.import_module(name)
    yield name
    for info in pkgutil.iter_modules(getattr(module, "__path__", [])):
        child = f"{name}.{info.name}"
        if child == ui or child.endswith(".__main__"):
            continue
        yield from walk(child) if info.ispkg else [child]

for name in walk(package):
    importlib.import_module(name)
    if any(n == "textual" or n.startswith("textual.") for n in sys.modules):
        print(name)
        break
"""


def textual_importers(package: str, path: Path) -> list[str]:
    """The first module of ``package`` (found on ``path``) that loads Textual, in a fresh interpreter."""
    result = subprocess.run([sys.executable, "-c", _FIND_TEXTUAL_IMPORTERS, package], cwd=path, capture_output=True,
                            text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(path)})
    assert result.returncode == 0, result.stderr
    return result.stdout.split()


def test_core_imports_without_textual() -> None:
    """Importing every core module must not pull in Textual: the engine runs headless."""
    assert textual_importers("vrimit_tui", ROOT) == []


def test_the_textual_check_reports_a_planted_import_and_spares_exactly_the_ui_package(tmp_path: Path) -> None:
    core = tmp_path / "core"
    for module, text in {"__init__.py": "", "engine.py": "import json\n", "ui/__init__.py": "import textual\n",
                         "ui/app.py": "import textual.app\n", "uikit.py": "", "deep/__init__.py": "",
                         "deep/ok.py": "from core import engine\n"}.items():
        (core / module).parent.mkdir(parents=True, exist_ok=True)
        (core / module).write_text(text)
    assert textual_importers("core", tmp_path) == []
    (core / "uikit.py").write_text("from textual.widgets import Static\n")  # named like ui, but core
    assert textual_importers("core", tmp_path) == ["core.uikit"]
    (core / "uikit.py").write_text("")
    (core / "deep" / "bad.py").write_text("import textual\n")
    assert textual_importers("core", tmp_path) == ["core.deep.bad"]


def test_a_textual_import_planted_in_a_copy_of_the_core_is_reported(tmp_path: Path) -> None:
    copy = tmp_path / "vrimit_tui"
    shutil.copytree(ROOT / "vrimit_tui", copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "ui").mkdir(exist_ok=True)
    (copy / "ui" / "__init__.py").write_text("import textual\n")
    (copy / "evaluation" / "planted.py").write_text("from textual.app import App\n")
    assert textual_importers("vrimit_tui", tmp_path) == ["vrimit_tui.evaluation.planted"]
