"""Evaluation loads a trained policy through the loader its caller injects (``CheckpointLoader``), not through
a module named in a string: without one a checkpoint file is refused in one line, and importing evaluation
imports nothing of learning."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vrimit_tui.errors import ConfigError
from vrimit_tui.evaluation.policies import CheckpointLoader, check_policy_spec, load_policy
from vrimit_tui.learning.checkpoint import CHECKPOINTS
from vrimit_tui.learning.errors import CheckpointError
from vrimit_tui.tasks.registry import make_task

ROOT = Path(__file__).resolve().parents[1]


def test_a_checkpoint_needs_the_callers_loader(tmp_path: Path) -> None:
    not_a_checkpoint = tmp_path / "policy.pt"
    not_a_checkpoint.write_bytes(b"not a zip archive")
    with pytest.raises(ConfigError, match="nothing here loads checkpoints"):
        check_policy_spec(str(not_a_checkpoint))
    assert isinstance(CHECKPOINTS, CheckpointLoader)
    with pytest.raises(CheckpointError):  # the injected loader reads the file, and finds it damaged
        load_policy(str(not_a_checkpoint), make_task("reach"), checkpoints=CHECKPOINTS)
    assert load_policy("random", make_task("reach")).act is not None  # built-ins need no loader


@pytest.mark.subprocess
def test_importing_evaluation_imports_nothing_of_learning() -> None:
    code = ("import sys\n"
            "import vrimit_tui.evaluation.policies, vrimit_tui.evaluation.parallel, vrimit_tui.evaluation.backends\n"
            "import vrimit_tui.evaluation.rollout, vrimit_tui.evaluation.ray_backend\n"
            "found = sorted(m for m in sys.modules if m.startswith('vrimit_tui.learning'))\n"
            "assert not found, found\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
