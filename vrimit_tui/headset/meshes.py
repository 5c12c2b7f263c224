"""Low-poly copies of the robot's visual meshes, so that TinyRenderer draws the arm at a video frame rate.

The xArm's visual STLs hold ~100k triangles (link2 alone 26k); TinyRenderer's cost is in them, not in
the pixels. Vertex clustering (snap vertices to a grid, merge, drop collapsed triangles) keeps the
silhouette at a few millimetres and cuts the count by ~20×. The copies and a URDF that names them are
written once, keyed by content, beside the simulator's derived URDF.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Final

import numpy as np

from vrimit_tui.robot.model import cache_dir, robot_urdf_path

CELL_M: Final = 0.008
"""Grid of the vertex clustering [m]: the detail the headset's 480-pixel view can show at arm's length."""
_STL_TRIANGLE = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def decimate_stl(data: bytes, cell: float) -> bytes:
    """A binary STL with its vertices clustered on a ``cell`` grid (mesh units) and degenerate faces dropped."""
    count = int.from_bytes(data[80:84], "little")
    tris = np.frombuffer(data, dtype=_STL_TRIANGLE, count=count, offset=84)["v"].astype(np.float64)
    keys = np.round(tris.reshape(-1, 3) / cell).astype(np.int64)
    _, ids, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    sums = np.zeros((len(ids), 3))
    np.add.at(sums, inverse.reshape(-1), tris.reshape(-1, 3))
    centres = sums / np.bincount(inverse.reshape(-1))[:, None]
    faces = inverse.reshape(-1, 3)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    v = centres[faces]
    normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    out = np.zeros(len(faces), dtype=_STL_TRIANGLE)
    out["normal"], out["v"] = normal, v
    return b"vrimit decimated".ljust(80, b"\0") + len(out).to_bytes(4, "little") + out.tobytes()


def _write_once(path: Path, data: bytes) -> None:
    if path.is_file() and path.stat().st_size == len(data):
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def render_urdf_path(cell_m: float = CELL_M) -> Path:
    """The simulator's robot URDF with every visual STL replaced by its decimated copy (collision unchanged)."""
    source = robot_urdf_path()
    tree = ET.parse(source)
    folder = cache_dir() / "render-meshes"
    for mesh in tree.getroot().iterfind(".//visual/geometry/mesh"):
        name = mesh.get("filename", "")
        if not name.lower().endswith(".stl"):
            continue
        data = Path(name).read_bytes()
        scale = float((mesh.get("scale") or "1").split()[0])
        digest = hashlib.sha256(data + f"{cell_m / scale:.9g}".encode()).hexdigest()[:16]
        target = folder / f"{Path(name).stem}-{digest}.stl"
        if not target.is_file():
            _write_once(target, decimate_stl(data, cell_m / scale))
        mesh.set("filename", str(target))
    text = ET.tostring(tree.getroot(), encoding="unicode")
    path = folder / f"robot-{hashlib.sha256(text.encode()).hexdigest()[:16]}.urdf"
    _write_once(path, text.encode())
    return path
