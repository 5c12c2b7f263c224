"""The operator app (Textual): the only package that imports Textual. ``make_app`` builds it."""

from vrimit_tui.ui.app import VrimitApp, make_app
from vrimit_tui.ui.config import AppConfig

__all__ = ["AppConfig", "VrimitApp", "make_app"]
