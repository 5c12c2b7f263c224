"""The 3D viewer: the simulated arm, its task and the operator's hand in a browser (viser), beside the loop.

``LiveViewer`` polls an engine's telemetry snapshots from a thread of its own at ≤ 30 Hz and draws
them (``ArmScene``); the engine never waits for it. ``ReplayViewer`` plays a recorded episode in
the same scene with a time slider. Nothing here imports Textual.
"""

from vrimit_tui.viewer.config import ViewerConfig, parse_viewer_address

__all__ = ["ViewerConfig", "parse_viewer_address"]
