"""The TCP receiver over real loopback connections: HTS's line pairs, reconnects, access rules, and
clients that misbehave (a megabyte line, no newline ever, a thousand connections)."""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.cli.args import Endpoint, endpoint
from vrimit_tui.errors import ConfigError
from vrimit_tui.hand.protocol import decode, encode_hts, encode_json
from vrimit_tui.hand.receiver import ReceiveBatch, ReceiverConfig, open_receiver
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, NATURAL_WRIST_QUAT_XYZW, SyntheticHand
from vrimit_tui.hand.tcp import IDLE_EVICT_S, READ_CAP_BYTES, TcpReceiver
from vrimit_tui.types import HandFrame

SOMAXCONN = int(Path("/proc/sys/net/core/somaxconn").read_text())
"""The kernel's cap on a listen queue."""

T0 = 1_700_000_000.0


def sample(hand: str = "right", seq: int = 0, pinch: float = 0.2) -> bytes:
    """One HTS sample as the app writes it to its TCP stream: both lines, then a newline."""
    frame = SyntheticHand(hand, "mediapipe21").frame(DEFAULT_CENTER_M[hand], NATURAL_WRIST_QUAT_XYZW[hand], pinch,
                                                     seq=seq, t_sample_s=T0 + seq / 90)
    return encode_hts(frame) + b"\n"


def tcp_receiver(**kwargs: object) -> TcpReceiver:
    rx = open_receiver(ReceiverConfig(port=0, transport="tcp", **kwargs))
    assert isinstance(rx, TcpReceiver)
    return rx


def connect(rx: TcpReceiver) -> socket.socket:
    return socket.create_connection(rx.address, timeout=2.0)


def drain_until(rx: TcpReceiver, done: Callable[[], bool], timeout_s: float = 3.0) -> ReceiveBatch:
    latest: dict[str, HandFrame] = {}
    raw: list[tuple[int, bytes]] = []
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        batch = rx.drain()
        latest.update(batch.latest)
        raw += batch.raw
        time.sleep(0.002)
    return ReceiveBatch(latest, raw)


def test_listen_addresses_parse_with_a_transport() -> None:
    assert endpoint("tcp://127.0.0.1:8000") == Endpoint("tcp", "127.0.0.1", 8000)
    assert endpoint("127.0.0.1:9000") == Endpoint("udp", "127.0.0.1", 9000)
    assert endpoint("udp://[::1]:9000") == Endpoint("udp", "::1", 9000)
    assert str(Endpoint("tcp", "::1", 8000)) == "tcp://[::1]:8000"
    for bad in ("http://127.0.0.1:80", "tcp://127.0.0.1", "tcp://nohost:1"):
        with pytest.raises(argparse.ArgumentTypeError):
            endpoint(bad)


def test_line_pairs_decode_as_the_udp_datagram_would_per_hand_and_connection() -> None:
    with tcp_receiver() as rx, connect(rx) as right, connect(rx) as left:
        rx.keep_raw = True
        right.sendall(sample("right", 0, pinch=0.1) + sample("right", 1, pinch=0.6))
        left.sendall(sample("left", 0))
        batch = drain_until(rx, lambda: rx.stats.accepted >= 3)
        stats = rx.stats
        assert stats.accepted == 3 and stats.dropped_total == 0 and stats.connections == 2
        assert set(batch.latest) == {"right", "left"}
        want = sample("right", 1, pinch=0.6).rstrip(b"\n")
        np.testing.assert_array_equal(batch.latest["right"].joints_m, decode(want, 0).joints_m)
        assert [d for _t, d in batch.raw].count(want) == 1  # what is recorded is the paired datagram
        assert stats.partial == {"wrist_only": 0, "landmarks_only": 0}


def test_lines_split_anywhere_still_pair_and_half_samples_are_counted() -> None:
    wrist, landmarks = sample("right", 2).rstrip(b"\n").split(b"\n")
    with tcp_receiver() as rx, connect(rx) as conn:
        for i in range(0, len(wrist) + 1 + len(landmarks) + 1, 97):  # one sample, in 97-byte writes
            conn.sendall((wrist + b"\n" + landmarks + b"\n")[i:i + 97])
            time.sleep(0.0005)
            rx.drain()
        drain_until(rx, lambda: rx.stats.accepted >= 1)
        conn.sendall(wrist + b"\n")  # the joint poses failed: a wrist line and nothing after it
        drain_until(rx, lambda: rx.stats.accepted >= 2)
        conn.sendall(b"\n" + landmarks + b"\n")  # the root pose failed: HTS's message starts with an empty line
        drain_until(rx, lambda: rx.stats.accepted >= 3)
        stats = rx.stats
    assert stats.accepted == 3 and stats.dropped_total == 0
    assert stats.partial == {"wrist_only": 1, "landmarks_only": 1}


def test_json_lines_work_and_binary_is_refused_for_tcp() -> None:
    frame = SyntheticHand().frame(DEFAULT_CENTER_M["right"], NATURAL_WRIST_QUAT_XYZW["right"], 0.1, seq=5,
                                  t_sample_s=T0)
    with tcp_receiver() as rx, connect(rx) as conn:
        conn.sendall(encode_json(frame) + b"\n" + b"Head pose:, 0, 1.6, 0, 0, 0, 0, 1\n")
        batch = drain_until(rx, lambda: rx.stats.received >= 2)
        assert batch.latest["right"].seq == 5 and rx.stats.head_poses == 1 and rx.stats.dropped_total == 0
    with pytest.raises(ConfigError, match="newline"):
        SenderConfig(transport="tcp", fmt="binary")


def test_a_headset_that_reconnects_is_served_again() -> None:
    with tcp_receiver() as rx:
        for attempt in range(3):
            with connect(rx) as conn:
                conn.sendall(sample("right", attempt))
                drain_until(rx, lambda n=attempt + 1: rx.stats.accepted >= n)
            drain_until(rx, lambda: rx.stats.connections == 0)
        with connect(rx):  # HTS probes the port with a connection it closes at once
            pass
        drain_until(rx, lambda: rx.stats.connections == 0)
        assert rx.stats.accepted == 3 and rx.stats.dropped_total == 0


def test_a_silent_connection_gives_its_slot_to_a_reconnecting_headset() -> None:
    with tcp_receiver(max_connections=1) as rx, connect(rx) as stale:
        stale.sendall(sample())
        drain_until(rx, lambda: rx.stats.accepted >= 1)
        with connect(rx):  # the slot's holder spoke just now: the newcomer is refused
            drain_until(rx, lambda: rx.stats.dropped["connection_limit"] >= 1)
        time.sleep(IDLE_EVICT_S)  # a Wi-Fi drop leaves such a half-open connection behind
        with connect(rx) as fresh:
            fresh.sendall(sample())
            drain_until(rx, lambda: rx.stats.accepted >= 2)
        assert rx.stats.accepted == 2 and rx.stats.dropped["connection_limit"] == 1
        assert closed_by_peer(stale)


def test_the_sender_streams_hts_over_tcp_and_reconnects_after_the_receiver_restarts() -> None:
    rx = tcp_receiver()
    port = rx.address[1]
    sender = HandSender(SenderConfig(target=("127.0.0.1", port), transport="tcp", fmt="hts", rate_hz=90.0,
                                     path="still"))
    sender.start()
    try:
        drain_until(rx, lambda: rx.stats.accepted >= 20)
        assert rx.stats.accepted >= 20 and rx.stats.dropped_total == 0
        rx.close()
        time.sleep(0.1)  # the sender's writes now fail: it counts them and reconnects once we listen again
        rx = open_receiver(ReceiverConfig(port=port, transport="tcp"))
        drain_until(rx, lambda: rx.stats.accepted >= 10)
        assert rx.stats.accepted >= 10 and sender.connects >= 2
    finally:
        sender.close()
        rx.close()


def test_access_rules_hold_for_tcp() -> None:
    with pytest.raises(ConfigError, match="allow-list"):
        ReceiverConfig(host="0.0.0.0", transport="tcp")
    with pytest.raises(ConfigError, match="cannot be signed"):
        ReceiverConfig(transport="tcp", key=b"0123456789abcdef-key")
    with tcp_receiver(allow_sources=("192.0.2.7",)) as rx, connect(rx) as conn:
        conn.sendall(sample())
        drain_until(rx, lambda: rx.stats.dropped["source_not_allowed"] >= 1)
        assert rx.stats.accepted == 0 and rx.stats.connections == 0
        assert closed_by_peer(conn)
    with tcp_receiver(allow_sources=("127.0.0.0/8",)) as rx, connect(rx) as conn:
        conn.sendall(sample())
        drain_until(rx, lambda: rx.stats.accepted >= 1)
        assert rx.stats.accepted == 1


def closed_by_peer(conn: socket.socket) -> bool:
    try:
        return conn.recv(1) == b""
    except ConnectionResetError:  # closed with our unread sample in its buffer
        return True


def held_bytes(rx: TcpReceiver) -> int:
    return sum(len(c.buf) for c in rx._conns.values())


@pytest.mark.slow
def test_a_megabyte_line_and_a_client_that_never_sends_a_newline_are_bounded() -> None:
    with tcp_receiver() as rx, connect(rx) as flood, connect(rx) as endless, connect(rx) as headset:
        flood.setblocking(False)
        endless.setblocking(False)
        megabyte = b"Right landmarks:, " + b"0.1234, " * (1_000_000 // 8) + b"\n"
        sent = {"flood": 0, "endless": 0}
        most_held = 0
        deadline = time.monotonic() + 10.0
        while (sent["flood"] < len(megabyte) or sent["endless"] < 2_000_000) and time.monotonic() < deadline:
            for name, sock, data in (("flood", flood, megabyte), ("endless", endless, b"9" * 65536)):
                if name == "flood" and sent[name] >= len(data):
                    continue
                with contextlib.suppress(BlockingIOError):
                    sent[name] += sock.send(data[sent[name] % len(data):][:65536])
            rx.drain()
            most_held = max(most_held, held_bytes(rx))
        headset.sendall(sample("right", 1))
        drain_until(rx, lambda: rx.stats.accepted >= 1)
        flood.setblocking(True)
        flood.sendall(sample("right", 2))  # after the megabyte line's newline, its connection works again
        drain_until(rx, lambda: rx.stats.accepted >= 2)
        stats = rx.stats
    assert sent["flood"] >= len(megabyte) and sent["endless"] >= 2_000_000
    assert stats.accepted == 2
    assert stats.dropped["oversized"] == 2  # one per overlong line, however long it grows
    assert most_held <= 2 * READ_CAP_BYTES


@pytest.mark.slow
def test_a_thousand_connections_are_refused_beyond_the_limit_and_the_headset_keeps_streaming() -> None:
    if SOMAXCONN < 1000:
        pytest.skip(f"net.core.somaxconn is {SOMAXCONN}: the kernel caps the listen queue below the burst")
    with tcp_receiver(max_connections=4) as rx, connect(rx) as headset:
        headset.sendall(sample("right", 0))  # its slot is earned by valid samples
        drain_until(rx, lambda: rx.stats.accepted >= 1)
        clients: list[socket.socket] = []
        most_open = 0
        try:
            for k in range(1000):
                client = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                client.setblocking(False)
                code = client.connect_ex(rx.address)
                assert code in (0, errno.EINPROGRESS, errno.EAGAIN)
                clients.append(client)
                if k % 8 == 7:  # the control loop keeps ticking while the flood arrives
                    rx.drain()
                    most_open = max(most_open, rx.stats.connections)
                    headset.sendall(sample("right", k))
            drain_until(rx, lambda: refused(rx) >= 997, timeout_s=12.0)
            # A tick busy accepting leaves its lines to the next; a sample handed over as two halves counts once.
            drain_until(rx, lambda: rx.stats.accepted - rx.stats.partial["landmarks_only"] >= 126)
            stats = rx.stats
            refused_now = refused(rx)
        finally:
            for client in clients:
                client.close()
    assert stats.connections == most_open == 4  # the headset and three of the flood
    # Every one of the flood beyond the limit is counted, never one more: its connections, earning nothing,
    # replace each other. (With a listen queue shorter than the burst, SYN cookies complete the handshake of the
    # overflow on the client while the kernel drops its last ACK: a client that sends nothing is never seen.)
    assert refused_now == 997
    # Every sample the headset sent during the flood was decoded. A tick that came later than the pairing
    # wait (a busy machine) hands a sample over as its two halves, each used: count those as one.
    halves = stats.partial
    assert halves["wrist_only"] == halves["landmarks_only"]
    assert stats.accepted - halves["landmarks_only"] == 126


def refused(rx: TcpReceiver) -> int:
    """Connections turned away or replaced for want of a slot."""
    return rx.stats.dropped["connection_limit"] + rx.stats.dropped["evicted"]


@pytest.mark.engine
@pytest.mark.subprocess
def test_the_engine_runs_headless_on_a_tcp_listener() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "vrimit_tui", "engine", "--headless", "--json", "--listen", "tcp://127.0.0.1:0",
         "--synthetic", "pick", "--duration", "3"],
        capture_output=True, text=True, timeout=120,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    packets = summary["packets"]
    assert packets["transport"] == "tcp" and packets["accepted"] > 30
    assert sum(packets["dropped"].values()) == 0 and summary["engage_count"] >= 1
