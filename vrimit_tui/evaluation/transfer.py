"""Files that travel between the driver and workers that share no disk: packed, unpacked, and re-pointed.

A job on a remote worker reads copies of its inputs (a demo store, a checkpoint) and writes into a
folder of its own; the folder comes back packed and replaces the matching entries of the job's
output folder on the driver. The files a run writes name the paths it ran on (``run.json``'s
store, a checkpoint's sources), so before packing, the worker re-points every path under its
copies at the driver's originals: what arrives reads as if the job had run on the driver.
"""

from __future__ import annotations

import io
import json
import re
import shutil
import tarfile
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

_TEXT_SUFFIXES = (".json", ".jsonl", ".zattrs")
"""Files whose paths are re-pointed as text (results, run descriptions, zarr attributes)."""
_CHECKPOINT_SUFFIX = ".pt"


def _extract(archive: tarfile.TarFile, folder: Path) -> None:
    # The "data" filter refuses absolute paths, links out of the folder and device files.
    archive.extractall(folder, filter="data")


def pack(path: Path) -> bytes:
    """A file or a folder (recursively) as an uncompressed tar under its own name (zarr chunks are compressed)."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as archive:
        archive.add(path, arcname=Path(path).name)
    return buffer.getvalue()


def pack_contents(folder: Path) -> bytes:
    """Every entry of ``folder`` (not the folder itself) as an uncompressed tar."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as archive:
        for entry in sorted(Path(folder).iterdir()):
            archive.add(entry, arcname=entry.name)
    return buffer.getvalue()


def unpack(blob: bytes, folder: Path) -> Path:
    """Extract what ``pack`` made into ``folder``; returns the path of the file or folder it held."""
    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(blob), mode="r") as archive:
        names = {Path(m.name).parts[0] for m in archive.getmembers()}
        if len(names) != 1:
            raise ValueError(f"a packed input holds one file or folder, this one {len(names)}")
        _extract(archive, folder)
    return folder / names.pop()


def install(blob: bytes, out: Path) -> list[str]:
    """Put what ``pack_contents`` made into ``out``: each top-level entry replaces the one of that name
    (so a job's files never mix with a stale copy of them); others in ``out`` stay. Returns the names."""
    out.mkdir(parents=True, exist_ok=True)
    incoming = Path(tempfile.mkdtemp(prefix=f".{out.name}.incoming-", dir=out.parent))
    try:
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r") as archive:
            _extract(archive, incoming)
        names = sorted(p.name for p in incoming.iterdir())
        for name in names:
            target = out / name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            elif target.exists() or target.is_symlink():
                target.unlink()
            (incoming / name).replace(target)
        return names
    finally:
        shutil.rmtree(incoming, ignore_errors=True)


def _prefixes(mapping: Mapping[str, str]) -> list[tuple[str, str]]:
    # Longest first, so a copy inside another copy is re-pointed by its own entry.
    return sorted(((str(old), str(new)) for old, new in mapping.items()), key=lambda kv: -len(kv[0]))


def relocate(value: Any, mapping: Mapping[str, str]) -> Any:
    """``value`` with every string that is a path under an ``old`` of ``mapping`` re-pointed under its ``new``
    (dicts, lists and tuples walked; anything else kept as is)."""
    return _relocated(value, _prefixes(mapping))[0]


def _relocated(v: Any, pairs: list[tuple[str, str]]) -> tuple[Any, int]:
    """(the re-pointed value, how many strings changed): tensors in a checkpoint do not compare to a bool."""
    if isinstance(v, str):
        for old, new in pairs:
            if v == old or v.startswith(old + "/"):
                return new + v[len(old):], 1
        return v, 0
    if isinstance(v, dict | list | tuple):
        items = [_relocated(x, pairs) for x in (v.values() if isinstance(v, dict) else v)]
        n = sum(c for _, c in items)
        if isinstance(v, dict):
            return dict(zip(v.keys(), (x for x, _ in items), strict=True)), n
        return type(v)(x for x, _ in items), n
    return v, 0


def relocate_tree(folder: Path, mapping: Mapping[str, str]) -> int:
    """Re-point the paths in the JSON files and vrimit checkpoints under ``folder``; returns the files changed."""
    pairs = [(json.dumps(old)[1:-1], json.dumps(new)[1:-1]) for old, new in _prefixes(mapping)]
    changed = 0
    for path in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        if path.name.endswith(_TEXT_SUFFIXES):
            text = path.read_text(encoding="utf-8")
            new_text = text
            for old, new in pairs:
                new_text = re.sub(re.escape(old) + r'(?=["/])', lambda _m, new=new: new, new_text)
            if new_text != text:
                path.write_text(new_text, encoding="utf-8")
                changed += 1
        elif path.suffix == _CHECKPOINT_SUFFIX:
            changed += _relocate_checkpoint(path, mapping)
    return changed


def _relocate_checkpoint(path: Path, mapping: Mapping[str, str]) -> int:
    from vrimit_tui.learning.checkpoint import load_checkpoint, save_checkpoint
    from vrimit_tui.learning.errors import CheckpointError

    try:
        payload = load_checkpoint(path).payload
    except CheckpointError:
        return 0  # not a vrimit checkpoint: nothing of ours to re-point
    moved, n = _relocated(payload, _prefixes(mapping))
    if n:
        save_checkpoint(path, moved)
    return int(n > 0)
