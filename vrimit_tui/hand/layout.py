"""Hand joint layouts: OpenXR's 26 joints and MediaPipe's 21 landmarks, and how they relate.

MediaPipe landmark i is OpenXR joint ``MEDIAPIPE21_TO_OPENXR26[i]`` (no palm, no metacarpals of
the four fingers); the Hand Tracking Streamer sends its 21 landmarks in the same order.
"""

from __future__ import annotations

from typing import Final, Literal

Layout = Literal["openxr26", "mediapipe21"]

OPENXR26_JOINTS: Final[tuple[str, ...]] = (
    "palm", "wrist",
    "thumb_metacarpal", "thumb_proximal", "thumb_distal", "thumb_tip",
    "index_metacarpal", "index_proximal", "index_intermediate", "index_distal", "index_tip",
    "middle_metacarpal", "middle_proximal", "middle_intermediate", "middle_distal", "middle_tip",
    "ring_metacarpal", "ring_proximal", "ring_intermediate", "ring_distal", "ring_tip",
    "little_metacarpal", "little_proximal", "little_intermediate", "little_distal", "little_tip",
)

MEDIAPIPE21_TO_OPENXR26: Final[tuple[int, ...]] = (
    1, 2, 3, 4, 5, 7, 8, 9, 10, 12, 13, 14, 15, 17, 18, 19, 20, 22, 23, 24, 25,
)

JOINT_COUNT: Final[dict[str, int]] = {"openxr26": 26, "mediapipe21": 21}

LAYOUT_CODES: Final[dict[str, int]] = {"openxr26": 0, "mediapipe21": 1}
"""Layout byte of the binary wire format."""


def joint_index(layout: Layout, name: str) -> int:
    """Index of the OpenXR-named joint ``name`` in an array of the given layout."""
    xr = OPENXR26_JOINTS.index(name)
    if layout == "openxr26":
        return xr
    try:
        return MEDIAPIPE21_TO_OPENXR26.index(xr)
    except ValueError:
        raise KeyError(f"joint {name!r} is not part of the {layout} layout") from None


WRIST: Final[dict[str, int]] = {lay: joint_index(lay, "wrist") for lay in JOINT_COUNT}
THUMB_TIP: Final[dict[str, int]] = {lay: joint_index(lay, "thumb_tip") for lay in JOINT_COUNT}
INDEX_TIP: Final[dict[str, int]] = {lay: joint_index(lay, "index_tip") for lay in JOINT_COUNT}
MIDDLE_PROXIMAL: Final[dict[str, int]] = {lay: joint_index(lay, "middle_proximal") for lay in JOINT_COUNT}
