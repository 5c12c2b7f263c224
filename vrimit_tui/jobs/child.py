"""The job process: ``python -m vrimit_tui.jobs.child FOLDER`` runs the folder's ``vrimit`` command.

It lowers its own priority first (``engine.realtime.lower_priority``: nice 19, SCHED_BATCH; every thread
and worker process it starts inherits it), runs
the command through the CLI's ``main`` (the code ``vrimit train|augment|eval`` runs, so a job and
a command line behave the same, Ctrl-C semantics included), and writes ``exit.json`` however the
command ends short of being killed.
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    from vrimit_tui.engine.realtime import lower_priority
    from vrimit_tui.jobs.record import read_record, write_exit

    if len(argv) != 1:
        print("usage: python -m vrimit_tui.jobs.child JOB_FOLDER", file=sys.stderr)
        return 2
    folder = Path(argv[0])
    record = read_record(folder)
    lower_priority()
    from vrimit_tui.cli.main import main as vrimit

    code = 1
    try:
        code = vrimit(list(record.argv))
    finally:
        write_exit(folder, code)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
