"""The command line agrees with the app: the same default stores, a help line for every option, a message
(never a traceback) for a missing package, and a help that loads no engine."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest
from store_helpers.toy import toy_demo_store

from vrimit_tui.cli import main as cli_main


@pytest.fixture
def runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("VRIMIT_RUNS", str(tmp_path / "runs"))
    monkeypatch.chdir(tmp_path)  # no runs/demos.zarr of the checkout's
    (tmp_path / "runs").mkdir()
    return tmp_path / "runs"


def _subparsers(parser: argparse.ArgumentParser, name: str = "vrimit"):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _subparsers(sub, f"{name} {sub_name}")


def test_every_option_of_every_command_has_a_help_line() -> None:
    missing = [f"{name} {'/'.join(a.option_strings)}" for name, p in _subparsers(cli_main.build_parser())
               for a in p._actions if a.option_strings and not a.help]
    assert missing == []


def test_demos_without_store_uses_the_one_store_the_app_records_into(runs: Path, capsys) -> None:
    toy_demo_store(runs / "demos-reach.zarr", 2, seed=1)
    assert cli_main.main(["demos", "list", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["store"] == str(runs / "demos-reach.zarr") and len(out["episodes"]) == 2


def test_demos_without_store_lists_the_stores_when_there_are_several(runs: Path, capsys) -> None:
    toy_demo_store(runs / "demos-reach.zarr", 1, seed=1)
    (runs / "demos-pick_place.zarr").mkdir()
    assert cli_main.main(["demos", "list"]) == 2
    err = capsys.readouterr().err
    assert "several demo stores" in err and "demos-reach.zarr" in err and "demos-pick_place.zarr" in err
    assert "Traceback" not in err


def test_demos_without_any_store_says_how_to_get_one(runs: Path, capsys) -> None:
    assert cli_main.main(["demos", "list"]) == 2
    assert "no demo store at" in capsys.readouterr().err


def test_a_missing_package_is_a_message_not_a_traceback(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    def needs_ray(_args: argparse.Namespace) -> int:
        import vrimit_no_such_package  # noqa: F401  (a package that is not installed, as ray may not be)

        return 0

    parser = cli_main.build_parser()
    monkeypatch.setattr(cli_main, "build_parser", lambda: parser)
    parser._subparsers._group_actions[0].choices["results"].set_defaults(_run=needs_ray)
    assert cli_main.main(["results"]) == 2
    err = capsys.readouterr().err
    assert "needs the Python package 'vrimit_no_such_package'" in err and "Traceback" not in err


@pytest.mark.subprocess
def test_the_parser_loads_no_engine() -> None:
    code = ("import sys; from vrimit_tui.cli.main import build_parser; build_parser(); "
            "print([m for m in ('vrimit_tui.engine.engine', 'torch', 'pybullet') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
