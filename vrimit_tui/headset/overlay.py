"""The text drawn onto each headset frame: what an operator in the headset must know without the terminal.

Recording state and time, the clutch, the camera; the task and its phase or success; the guidance
distances of ``tasks/guidance.py`` (fingers to cube and cube to goal, or tip to target, in cm). Big white text on a
dark band at the top, so it reads at a headset's pixel density.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.tasks.guidance import guidance_from_snapshot

BAND_ROWS_PER_360 = 80
"""Height of the overlay band (three lines) at a 360-row frame (scaled with the frame)."""
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_RED, _GREEN, _WHITE, _AMBER = (255, 70, 60), (90, 230, 90), (255, 255, 255), (255, 200, 60)


def guidance_cm(t: Telemetry, task: str | None = None) -> dict[str, float]:
    """Distances the operator steers by [cm], from the guidance core (``tasks/guidance.py``): fingers to
    cube and cube to goal for pick-and-place, tip to target for reach."""
    g = guidance_from_snapshot(t, task)
    out: dict[str, float] = {}
    for name, vec in (("target", g.tip_to_target_cm), ("cube", g.fingers_to_cube_cm), ("goal", g.cube_to_goal_cm)):
        if vec is not None and all(math.isfinite(v) for v in vec):
            out[name] = math.hypot(*vec)
    return out


def overlay_lines(t: Telemetry, task: str, camera: str) -> list[tuple[str, tuple[int, int, int]]]:
    """The overlay's three lines of text and their colours (RGB): recording and clutch, task, distances."""
    if t.recording:
        rec = (f"REC {t.recording_s:5.1f}s", _RED)
    elif t.has_episode:
        rec = (f"STOPPED {t.recording_s:.1f}s", _AMBER)
    else:
        rec = ("not recording", _WHITE)
    clutch = "ENGAGED" if t.engaged else ("released" if t.tracked else "no hand")
    g = guidance_from_snapshot(t, task if task != "free" else None)
    state = "SUCCESS" if g.success else (g.phase or "no task")
    dist = "  ".join(f"{name} {cm:4.1f}cm" for name, cm in guidance_cm(t, task if task != "free" else None).items())
    name = task if task not in ("", "free") else g.task
    return [
        (f"{rec[0]}  {clutch}  [{camera}]", rec[1]),
        (f"{name}: {state}", _GREEN if g.success else _WHITE),
        (dist, _WHITE),
    ]


def draw_overlay(image: np.ndarray, t: Telemetry, task: str, camera: str) -> np.ndarray:
    """``image`` (H, W, 3 RGB, modified in place and returned) with the overlay band on top."""
    h, w = image.shape[:2]
    band = round(BAND_ROWS_PER_360 * h / 360)
    image[:band] = (image[:band].astype(np.uint16) * 3 // 10).astype(np.uint8)
    scale = 0.62 * h / 360
    thick = max(1, round(1.6 * h / 360))
    lines = overlay_lines(t, task, camera)
    for k, (text, colour) in enumerate(lines):
        y = round((k + 1) * band / len(lines)) - math.ceil(band * 0.09)
        cv2.putText(image, text, (round(0.02 * w), y), _FONT, scale, colour, thick, cv2.LINE_AA)
    return image
