"""Scene seeds are never handed out twice: two apps on one store, or an app and ``vrimit collect``, each get
the lowest seed of the task that is neither in the store nor claimed by a live recorder."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from store_helpers.toy import toy_demo_store

from vrimit_tui.session.config import SessionConfig
from vrimit_tui.session.session import TeleopSession
from vrimit_tui.store.seeds import SeedClaims
from vrimit_tui.store.store import DemoStore
from vrimit_tui.waiting import wait_for


def _session(store: Path, first_seed: int | None = None) -> TeleopSession:
    return TeleopSession(SessionConfig(task="reach", store=store, first_seed=first_seed))


def test_two_sessions_on_one_store_never_get_the_same_seed(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    a, b = _session(store), _session(store)
    assert (a._first_seed(), b._first_seed()) == (0, 1)
    a.seed = 0
    assert a._advance_seed() == 2  # n: the next free one, not b's
    a.stop()  # releases 0 and 2 (nothing was saved)
    c = _session(store)
    assert c._first_seed() == 0
    b.stop()
    c.stop()
    assert not (tmp_path / ".demos.zarr.seeds").exists()


def test_the_next_seed_is_the_lowest_the_store_does_not_hold(tmp_path: Path) -> None:
    store = toy_demo_store(tmp_path / "demos.zarr", 3, seed=1)  # seeds 0, 1, 2
    with DemoStore.open(store, writable=True) as s:
        s.discard(s.episodes()[1].id)  # a discarded scene was shown: it stays used
    session = _session(store)
    assert session._first_seed() == 3
    explicit = _session(store, first_seed=40)
    assert explicit._first_seed() == 40
    explicit.seed = 40
    assert explicit._advance_seed() == 41


def test_a_claim_of_a_process_that_is_gone_is_taken_over(tmp_path: Path) -> None:
    store = tmp_path / "demos.zarr"
    code = (f"from pathlib import Path; from vrimit_tui.store.seeds import SeedClaims; "
            f"print(SeedClaims(Path({str(store)!r}), 'reach').next(), flush=True); import time; time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": os.environ.get("PYTHONPATH", "")})
    try:
        assert holder.stdout.readline().strip() == "0"
        mine = SeedClaims(store, "reach")
        assert mine.next() == 1  # the live claim is respected
        holder.kill()
        holder.wait()
        assert SeedClaims(store, "reach").next() == 0  # the dead one is not
    finally:
        holder.kill()
        holder.wait()


def test_collect_beside_an_app_records_other_seeds(tmp_path: Path) -> None:
    store = tmp_path / "demos-reach.zarr"
    app = _session(store)
    assert app._first_seed() == 0  # the app shows scene 0 and has not saved it yet
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "vrimit_tui", "collect", "--task", "reach", "--episodes", "2",
                    "--store", str(store), "--json"], check=True, capture_output=True, timeout=300,
                   env={**os.environ, "PYTHONPATH": os.environ.get("PYTHONPATH", "")})
    wait_for(lambda: store.exists(), 5, "the store")
    with DemoStore.open(store) as s:
        assert sorted(i.seed for i in s.episodes()) == [1, 2], f"after {time.monotonic() - t0:.0f} s"
    app.seed = 0
    assert app._advance_seed() == 3
    app.stop()
