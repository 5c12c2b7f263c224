"""``--backend local|ray``, ``--address`` and ``--shared``: where ``eval``, ``bench fig4`` and ``sweep`` run."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that pick a backend (``vrimit_tui.evaluation.backends``)."""
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="local: worker processes of this machine (the default); ray: Ray tasks "
                             "(needs the [ray] extra)")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="with --backend ray: the cluster to join (auto, HOST:PORT or ray://HOST:PORT); "
                             "default: a private Ray instance on this machine with --workers CPUs")
    parser.add_argument("--shared", type=Path, action="append", default=[], metavar="PATH",
                        help="with --backend ray: a folder every worker sees at the same path; stores, "
                             "checkpoints and output folders under it are used in place instead of "
                             "travelling through Ray's object store (repeatable)")


def backend_from_args(args: argparse.Namespace, workers: int | None = None):
    """The backend the options name; ``workers`` = local processes or the CPUs of a private Ray instance."""
    from vrimit_tui.evaluation.backends import make_backend

    return make_backend(args.backend, workers=workers, address=args.address, shared=args.shared)
