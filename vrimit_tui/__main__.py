"""``python -m vrimit_tui`` runs the ``vrimit`` command line."""

import sys

from vrimit_tui.cli.main import main

sys.exit(main())
