"""Access control seen from another host: a second network namespace sends to a real engine.

A veth pair joins a fresh namespace (the "LAN") to this one. The engine listens on the host end's
address with the rules an operator would give it (``--allow``, a key from ``VRIMIT_KEY_FILE``);
inside the namespace the real ``vrimit send`` streams a hand from an address the rules allow or
not, chosen by the namespace's route (``src``). The arm must stay put for a refused source, with
every datagram counted under its reason, and follow an accepted one.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.cli.engine_options import add_engine_options, engine_config_from
from vrimit_tui.engine.process import EngineProcess

ROOT = Path(__file__).resolve().parents[1]
SEND_S = 0.6
"""How long a refused stream runs [s] (90 Hz: 54 datagrams)."""
FOLLOW_S = 3.0
"""How long an accepted stream runs [s]: the line path moves 10 cm in 2 s and 5 cm back in the next
second, so the TCP moves at least 3.5 cm from wherever it engaged in the first 1.5 s."""


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


def _netns_possible() -> str | None:
    """Why a namespace cannot be made here, or None."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating a network namespace needs root (CI runs as root)"
    name = f"vrimit-probe-{secrets.token_hex(3)}"
    made = _ip("netns", "add", name)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    _ip("netns", "del", name)
    return None


@dataclass(frozen=True)
class Lan:
    """A namespace joined by a veth pair: the engine's address and the namespace's two source addresses."""

    ns: str
    peer: str
    engine_ip: str
    allowed_ip: str
    other_ip: str

    def use_source(self, ip: str) -> None:
        """Make the namespace send from ``ip`` (the kernel's source choice for the subnet)."""
        subnet = self.engine_ip.rsplit(".", 1)[0] + ".0/24"
        _check(_ip("-n", self.ns, "route", "replace", subnet, "dev", self.peer, "src", ip))

    def send(self, port: int, *args: str, env: dict[str, str] | None = None) -> dict:
        """Run ``vrimit send`` inside the namespace to the engine; its JSON summary."""
        full_env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
        for name in ("VRIMIT_KEY", "VRIMIT_KEY_FILE"):
            full_env.pop(name, None)
        full_env.update(env or {})
        out = subprocess.run(
            ["ip", "netns", "exec", self.ns, sys.executable, "-m", "vrimit_tui", "send", "--to",
             f"{self.engine_ip}:{port}", "--rate", "90", "--path", "line", "--json", *args],
            capture_output=True, text=True, timeout=60, env=full_env, cwd=ROOT,
        )
        assert out.returncode == 0, out.stderr
        summary = json.loads(out.stdout)
        assert summary["sent"] > 0 and summary["send_errors"] == 0, summary
        return summary


def _check(result: subprocess.CompletedProcess[str]) -> None:
    assert result.returncode == 0, f"{' '.join(result.args)}: {result.stderr.strip()}"


@pytest.fixture(scope="module")
def lan() -> Iterator[Lan]:
    why = _netns_possible()
    if why is not None:
        pytest.skip(why)
    tag = secrets.token_hex(3)
    ns, host_if, peer_if = f"vrimit-{tag}", f"vrh{tag}", f"vrn{tag}"
    net = f"10.{200 + secrets.randbelow(50)}.{secrets.randbelow(250) + 1}"
    lan = Lan(ns=ns, peer=peer_if, engine_ip=f"{net}.1", allowed_ip=f"{net}.2", other_ip=f"{net}.3")
    try:
        for args in (("netns", "add", ns),
                     ("link", "add", host_if, "type", "veth", "peer", "name", peer_if),
                     ("link", "set", peer_if, "netns", ns),
                     ("addr", "add", f"{lan.engine_ip}/24", "dev", host_if),
                     ("link", "set", host_if, "up"),
                     ("-n", ns, "addr", "add", f"{lan.allowed_ip}/24", "dev", peer_if),
                     ("-n", ns, "addr", "add", f"{lan.other_ip}/24", "dev", peer_if),
                     ("-n", ns, "link", "set", peer_if, "up"),
                     ("-n", ns, "link", "set", "lo", "up")):
            _check(_ip(*args))
        yield lan
    finally:
        _ip("link", "del", host_if)  # deleting one end removes the pair
        _ip("netns", "del", ns)


def _engine(lan: Lan, *args: str) -> EngineProcess:
    import argparse

    parser = argparse.ArgumentParser()
    add_engine_options(parser)
    options = parser.parse_args(["--listen", f"{lan.engine_ip}:0", "--rate", "250", "--no-realtime", *args])
    return EngineProcess(engine_config_from(options))


def _wait_until(proc: EngineProcess, done, timeout_s: float = 10.0):
    deadline = time.monotonic() + timeout_s
    snap = proc.snapshot()
    while not done(snap) and time.monotonic() < deadline:
        time.sleep(0.05)
        snap = proc.snapshot()
    return snap


def _refused(proc: EngineProcess, lan: Lan, source: str, reason: str, *args: str,
             env: dict[str, str] | None = None) -> int:
    """Stream from ``source``: every datagram is counted under ``reason`` and the arm does not move."""
    lan.use_source(source)
    before = proc.snapshot()
    summary = lan.send(proc.address[1], "--duration", str(SEND_S), *args, env=env)
    total = before.received + summary["sent"]  # drop counters are published at ~10 Hz: wait for them too
    snap = _wait_until(proc, lambda s: s.received >= total and s.accepted + sum(s.drops.values()) >= total)
    assert snap.received - before.received == summary["sent"]
    assert snap.drops[reason] - before.drops[reason] == summary["sent"], {r: n for r, n in snap.drops.items() if n}
    assert snap.accepted == before.accepted and not snap.engaged and not snap.tracked
    np.testing.assert_allclose(snap.tcp_pos_m, before.tcp_pos_m, atol=1e-3)
    return summary["sent"]


def _follows(proc: EngineProcess, lan: Lan, source: str, *args: str, env: dict[str, str] | None = None) -> float:
    """Stream from ``source``: the arm engages and follows the 10 cm line; how far the TCP moved [m]."""
    lan.use_source(source)
    before = proc.snapshot()
    with ThreadPoolExecutor(1) as pool:
        sending = pool.submit(lan.send, proc.address[1], "--duration", str(FOLLOW_S), *args, env=env)
        engaged = _wait_until(proc, lambda s: s.engaged or sending.done(), timeout_s=FOLLOW_S + 10.0)
        assert engaged.engaged, f"the arm never engaged on the allowed stream: {engaged.drops}"
        start, moved = np.array(engaged.tcp_pos_m), 0.0
        while not sending.done():
            moved = max(moved, float(np.linalg.norm(np.array(proc.snapshot().tcp_pos_m) - start)))
            time.sleep(0.02)
        summary = sending.result()  # re-raises what failed in the namespace
    snap = proc.snapshot()
    assert snap.accepted - before.accepted >= 0.9 * summary["sent"]
    assert snap.sender.startswith(f"{source}:")
    return moved


def test_only_an_allowed_source_moves_the_arm(lan: Lan) -> None:
    with _engine(lan, "--allow", lan.allowed_ip) as proc:
        _refused(proc, lan, lan.other_ip, "source_not_allowed", "--format", "json")
        assert _follows(proc, lan, lan.allowed_ip, "--format", "json") > 0.03


def test_with_a_key_and_an_allow_list_both_must_hold(lan: Lan, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    key_file = tmp_path / "key"
    key_file.write_bytes(secrets.token_hex(16).encode())
    env = {"VRIMIT_KEY_FILE": str(key_file)}
    monkeypatch.setenv("VRIMIT_KEY_FILE", str(key_file))  # the engine reads its key from the environment
    proc = _engine(lan, "--allow", lan.allowed_ip)
    monkeypatch.delenv("VRIMIT_KEY_FILE")
    assert proc.config.receiver.key == key_file.read_bytes()
    with proc:
        _refused(proc, lan, lan.other_ip, "source_not_allowed", "--format", "binary", env=env)  # signed
        _refused(proc, lan, lan.allowed_ip, "missing_hmac", "--format", "json")
        _refused(proc, lan, lan.allowed_ip, "bad_hmac", "--format", "binary",
                 env={"VRIMIT_KEY": secrets.token_hex(16)})
        assert _follows(proc, lan, lan.allowed_ip, "--format", "binary", "--key-file", str(key_file)) > 0.03
        assert proc.snapshot().drops["replayed"] == proc.snapshot().drops["clock_skew"] == 0


def test_with_a_key_alone_any_source_that_signs_moves_the_arm(lan: Lan, tmp_path: Path) -> None:
    key_file = tmp_path / "key"
    key_file.write_bytes(secrets.token_hex(16).encode())
    with _engine(lan, "--key-file", str(key_file)) as proc:
        _refused(proc, lan, lan.other_ip, "missing_hmac", "--format", "binary")
        assert _follows(proc, lan, lan.other_ip, "--format", "binary", "--key-file", str(key_file)) > 0.03
