"""The text drawn onto each headset frame: what an operator in the headset must know without the terminal.

Recording state and time, the task and whether it counts as a success now, the clutch, the camera,
and the guidance distances (gripper to cube, gripper or cube to the goal, in cm). Big white text on a
dark band at the top, so it reads at a headset's pixel density.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vrimit_tui.engine.telemetry import Telemetry

BAND_ROWS_PER_360 = 58
"""Height of the overlay band at a 360-row frame (scaled with the frame)."""
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_RED, _GREEN, _WHITE, _AMBER = (255, 70, 60), (90, 230, 90), (255, 255, 255), (255, 200, 60)


def guidance_cm(t: Telemetry) -> dict[str, float]:
    """Distances the operator steers by [cm]: TCP to cube, cube (or TCP without one) to the goal."""
    out: dict[str, float] = {}
    tcp = np.asarray(t.tcp_pos_m)
    if np.isfinite(t.object_pos_m).all():
        out["cube"] = 100.0 * float(np.linalg.norm(tcp - t.object_pos_m))
        if np.isfinite(t.goal_pos_m).all():
            out["goal"] = 100.0 * float(np.linalg.norm(np.asarray(t.object_pos_m) - t.goal_pos_m))
    elif np.isfinite(t.goal_pos_m).all():
        out["target"] = 100.0 * float(np.linalg.norm(tcp - t.goal_pos_m))
    return out


def overlay_lines(t: Telemetry, task: str, camera: str) -> list[tuple[str, tuple[int, int, int]]]:
    """The overlay's two lines of text and their colours (RGB)."""
    if t.recording:
        rec = (f"REC {t.recording_s:5.1f}s", _RED)
    elif t.has_episode:
        rec = (f"STOPPED {t.recording_s:.1f}s", _AMBER)
    else:
        rec = ("not recording", _WHITE)
    success = "" if t.success_now is None else (": SUCCESS" if t.success_now else ": not yet")
    clutch = "ENGAGED" if t.engaged else ("released" if t.tracked else "no hand")
    first = f"{rec[0]}  {task}{success}  {clutch}"
    colour = rec[1] if t.recording else (_GREEN if t.success_now else _WHITE)
    dist = "  ".join(f"{name} {cm:4.1f}cm" for name, cm in guidance_cm(t).items())
    return [(first, colour), (f"{dist}  [{camera}]".strip(), _WHITE)]


def draw_overlay(image: np.ndarray, t: Telemetry, task: str, camera: str) -> np.ndarray:
    """``image`` (H, W, 3 RGB, modified in place and returned) with the overlay band on top."""
    h, w = image.shape[:2]
    band = round(BAND_ROWS_PER_360 * h / 360)
    image[:band] = (image[:band].astype(np.uint16) * 3 // 10).astype(np.uint8)
    scale = 0.62 * h / 360
    thick = max(1, round(1.6 * h / 360))
    for k, (text, colour) in enumerate(overlay_lines(t, task, camera)):
        y = round((k + 1) * band / 2) - math.ceil(band * 0.12)
        cv2.putText(image, text, (round(0.02 * w), y), _FONT, scale, colour, thick, cv2.LINE_AA)
    return image
