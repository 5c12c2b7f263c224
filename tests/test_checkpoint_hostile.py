"""Hostile checkpoint files: a zip bomb is refused by its sizes before anything is unpacked, and a
pickle that asks to run code is refused as that (not as "damaged")."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import pytest
import torch

from vrimit_tui.learning.checkpoint import check_file, load_checkpoint
from vrimit_tui.learning.errors import CheckpointError


class _RunsCode:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.system, ("touch /tmp/vrimit-pwned",))


def test_a_zip_that_expands_far_beyond_its_size_is_refused_before_unpacking(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.pt"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as archive, \
            archive.open("archive/data.pkl", "w", force_zip64=True) as entry:
        block = bytes(1 << 20)
        for _ in range(256):  # 256 MiB of zeros, about 250 KB on disk
            entry.write(block)
    assert bomb.stat().st_size < 2 << 20
    for load in (check_file, load_checkpoint):
        with pytest.raises(CheckpointError, match="unpack to 268435456") as err:
            load(bomb)
        assert "damaged" not in str(err.value)


def test_a_pickle_that_asks_to_run_code_is_named_as_such(tmp_path: Path) -> None:
    evil = tmp_path / "evil.pt"
    torch.save({"format": "vrimit-checkpoint", "x": _RunsCode()}, evil)
    with pytest.raises(CheckpointError, match="asks to run code") as err:
        load_checkpoint(evil)
    assert "system" in str(err.value) and "damaged" not in str(err.value)
