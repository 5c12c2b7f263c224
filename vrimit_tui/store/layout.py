"""The on-disk layout of a demo store (see docs/store.md): groups, arrays, attribute keys.

Diffusion Policy's ReplayBuffer reads ``data/<key>`` and ``meta/episode_ends``; the full-rate
trajectory and the raw stream have their own lengths, so they live in groups of their own with
their own ``episode_ends``. Everything vrimit keeps beside the arrays is zarr attributes, so a
plain zarr reader sees only groups and arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

FORMAT_NAME = "vrimit-demo-store"
FORMAT_VERSION = 1

MARKER_KEY = "vrimit_store"
"""Root ``.zattrs``: format name, version, generation (bumped by every compact), creation time."""
WRITER_KEY = "vrimit_writer"
"""Root ``.zattrs``: pid/host/command of the last process that took the writer lock."""
COMMIT_KEY = "vrimit_commit"
"""``meta/.zattrs``: the commit record (schema, per-episode metadata and ends); the source of truth."""
PENDING_KEY = "vrimit_unfinished_save"
"""``data/.zattrs``: a save whose rows are all written but which is not committed yet."""

GROUPS: tuple[str, ...] = ("data", "meta", "traj", "raw")

Space = Literal["data", "traj", "raw_packets", "raw_bytes"]
SPACES: tuple[Space, ...] = ("data", "traj", "raw_packets", "raw_bytes")
"""The four row counts of an episode: pairs, control ticks, datagrams, datagram bytes."""

Cols = Literal["state", "action", "joints"] | None


@dataclass(frozen=True, slots=True)
class ArraySpec:
    """One concatenated array: its key, the row space it lives in, dtype and column count."""

    key: str
    space: Space
    dtype: str
    cols: Cols = None


ARRAYS: tuple[ArraySpec, ...] = (
    ArraySpec("data/state", "data", "float32", "state"),
    ArraySpec("data/action", "data", "float32", "action"),
    ArraySpec("data/t_s", "data", "float64"),
    ArraySpec("data/lost", "data", "bool"),
    ArraySpec("traj/t_ns", "traj", "int64"),
    ArraySpec("traj/q_rad", "traj", "float32", "joints"),
    ArraySpec("traj/q_cmd_rad", "traj", "float32", "joints"),
    ArraySpec("traj/gripper_cmd", "traj", "float32"),
    ArraySpec("traj/lost", "traj", "bool"),
    ArraySpec("raw/bytes", "raw_bytes", "uint8"),
    ArraySpec("raw/packet_ends", "raw_packets", "int64"),
    ArraySpec("raw/t_recv_ns", "raw_packets", "int64"),
)
"""The episode arrays, created with the first episode (their widths come from its schema)."""

MIRRORS: tuple[tuple[str, Space], ...] = (
    ("meta/episode_ends", "data"),
    ("traj/episode_ends", "traj"),
    ("raw/episode_ends", "raw_packets"),
)
"""int64 exclusive end of each episode per time base, for plain zarr readers. Derived from the
commit record and repaired from it; vrimit itself never trusts them."""
