"""Key files and allow-lists that an accident makes unsafe: a key file others can read, a device or a
FIFO named as the key file, a huge file, and an allow-list that allows everyone."""

from __future__ import annotations

import argparse
import logging
import os
import threading
from pathlib import Path

import pytest

from vrimit_tui.cli.engine_options import add_engine_options, engine_config_from
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.protocol import MAX_KEY_FILE_BYTES, read_key_file

KEY = b"0123456789abcdef0123456789abcdef\n"


def _key_file(tmp_path: Path, mode: int) -> Path:
    path = tmp_path / "hand.key"
    path.write_bytes(KEY)
    path.chmod(mode)
    return path


def test_a_key_file_other_users_can_read_or_write_is_used_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture,
) -> None:
    with caplog.at_level(logging.WARNING):
        assert read_key_file(_key_file(tmp_path, 0o600)) == KEY.strip()
    assert caplog.records == []
    for mode, word in ((0o644, "readable"), (0o666, "writable")):
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            assert read_key_file(_key_file(tmp_path, mode)) == KEY.strip()
        assert any(word in r.getMessage() and "chmod 600" in r.getMessage() for r in caplog.records)


def test_a_device_a_fifo_and_a_huge_file_are_refused_without_reading_them(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a regular file"):
        read_key_file("/dev/zero")  # today: reads until memory runs out
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    result: list[BaseException] = []

    def read() -> None:
        try:
            read_key_file(fifo)  # today: blocks until a writer opens it
        except BaseException as exc:
            result.append(exc)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(5.0)
    if reader.is_alive():  # unblock it, then fail
        with open(fifo, "wb"):
            pass
        pytest.fail("reading a FIFO as the key file blocked")
    assert isinstance(result[0], ConfigError) and "not a regular file" in str(result[0])
    big = tmp_path / "big.key"
    big.write_bytes(b"k" * (MAX_KEY_FILE_BYTES + 1))
    big.chmod(0o600)
    with pytest.raises(ConfigError, match="only the key"):
        read_key_file(big)


def test_an_allow_list_that_allows_everyone_is_warned_about(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    add_engine_options(parser)
    for allow in ("0.0.0.0/0", "::/0"):
        listen = "udp://0.0.0.0:0" if ":" not in allow.partition("/")[0] else "udp://[::]:0"
        config = engine_config_from(parser.parse_args(["--listen", listen, "--allow", allow]))
        assert config.receiver.allow_sources == (allow,)
        assert "allows every address" in capsys.readouterr().err
    engine_config_from(parser.parse_args(["--listen", "udp://0.0.0.0:0", "--allow", "192.168.1.0/24"]))
    assert capsys.readouterr().err == ""
