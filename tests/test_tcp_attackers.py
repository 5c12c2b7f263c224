"""TCP clients that attack the control loop's drain: blank lines, slow senders holding slots, and a
hypothesis-drawn mix of blank, overlong, junk and valid lines, checking counts and the work each
``drain()`` does (lines examined and bytes read, bounds that do not depend on the machine's speed)."""

from __future__ import annotations

import contextlib
import socket
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_tcp import T0, connect, drain_until, sample, tcp_receiver

from vrimit_tui.hand.protocol import encode_json
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, NATURAL_WRIST_QUAT_XYZW, SyntheticHand
from vrimit_tui.hand.tcp import READ_CAP_BYTES, UNEARNED_READ_BYTES, UNEARNED_READ_EVERY_S, TcpReceiver

_HAND = SyntheticHand("right", "openxr26")


def json_line(seq: int) -> bytes:
    frame = _HAND.frame(DEFAULT_CENTER_M["right"], NATURAL_WRIST_QUAT_XYZW["right"], 0.2, seq=seq,
                        t_sample_s=T0 + seq / 90)
    return encode_json(frame) + b"\n"


def read_bound(rx: TcpReceiver) -> int:
    """The most bytes the next ``drain()`` may read: ``READ_CAP_BYTES`` from each connection that earned its slot,
    ``UNEARNED_READ_BYTES`` from each other (one earned now may lose it by the drain, never the reverse)."""
    now_ns = time.time_ns()
    return sum(READ_CAP_BYTES if rx._earned(c, now_ns) else UNEARNED_READ_BYTES for c in rx._conns.values())


def checked_drain(rx: TcpReceiver, limit: int) -> int:
    """One ``drain()``, asserting its bounds on lines examined and bytes read; returns the bytes read."""
    bound = read_bound(rx)
    rx.drain()
    assert rx.last_drain_work <= limit
    assert rx.last_drain_bytes <= bound
    return rx.last_drain_bytes


def drain_all(rx: TcpReceiver, done: object, limit: int, timeout_s: float = 10.0) -> int:
    """Drain until ``done()``; asserts every drain's bounds; returns the most lines one drain examined."""
    most = 0
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:  # type: ignore[operator]
        checked_drain(rx, limit)
        assert all(len(c.buf) <= 2 * READ_CAP_BYTES for c in rx._conns.values())  # docs/protocol.md
        most = max(most, rx.last_drain_work)
        time.sleep(0.001)
    return most


def test_a_client_sending_only_blank_lines_is_counted_and_costs_one_step_per_read() -> None:
    blank = b"\n" * 200_000 + b" \t\r\n" * 50_000
    with tcp_receiver() as rx, connect(rx) as attacker, connect(rx) as headset:
        attacker.sendall(blank)
        for seq in range(20):
            headset.sendall(sample("right", seq))
        total = 250_000
        most = drain_all(rx, lambda: rx.stats.dropped["blank_line"] == total - 1
                         and rx.stats.accepted - rx.stats.partial["landmarks_only"] >= 20, limit=256)
        stats = rx.stats
    assert stats.dropped["blank_line"] == total - 1  # one empty line is HTS framing; the rest is counted
    assert stats.accepted - stats.partial["landmarks_only"] == 20
    assert stats.received == stats.accepted + sum(stats.dropped.values())
    assert most <= 256


def test_a_blank_line_flood_is_read_a_sample_s_worth_per_drain_while_the_headset_is_read_in_full() -> None:
    # A time budget that never runs out: the bound on bytes read is what holds the flood back.
    with tcp_receiver(drain_budget_s=10.0) as rx, connect(rx) as attacker, connect(rx) as headset:
        headset.sendall(sample("right", 0))
        drain_all(rx, lambda: rx.stats.accepted >= 1, limit=256)  # the headset earns its slot
        attacker.setblocking(False)
        flooded = 0
        with contextlib.suppress(BlockingIOError):
            while True:  # until the kernel's buffers are full
                flooded += attacker.send(b"\n" * 65536)
        headset.sendall(b"".join(sample("right", seq) for seq in range(1, 201)))  # 120 KB: read 64 KiB a drain
        time.sleep(0.05)
        t0 = time.monotonic()
        for _ in range(50):
            checked_drain(rx, 256)
            time.sleep(0.001)
        elapsed_s = time.monotonic() - t0
        stats = rx.stats
    reads = (stats.dropped["blank_line"] + 1) / UNEARNED_READ_BYTES  # its first line is framing
    assert flooded > 50 * UNEARNED_READ_BYTES
    # The flood: a sample's worth at a time, at most once per 10 ms, all of it counted; today 64 KiB a drain.
    assert reads == int(reads) and 1 <= reads <= 1 + elapsed_s / UNEARNED_READ_EVERY_S
    assert stats.accepted - stats.partial["landmarks_only"] == 201  # the headset's burst, in full
    assert stats.received == stats.accepted + stats.dropped["blank_line"]


def test_a_new_headset_s_first_sample_is_taken_on_its_first_read_beside_seven_floods() -> None:
    with tcp_receiver(max_connections=8, drain_budget_s=10.0) as rx:
        floods = [connect(rx) for _ in range(7)]
        try:
            drain_until(rx, lambda: rx.stats.connections == 7)
            for f in floods:
                f.sendall(b"\n" * 200_000)
            time.sleep(0.05)
            checked_drain(rx, 256)  # each flood read once: now throttled for 10 ms
            with connect(rx) as headset:
                headset.sendall(sample("right", 0))
                drain_until(rx, lambda: rx.stats.connections == 8, timeout_s=5.0)  # accepted, not yet read
                time.sleep(0.02)
                before = rx.stats.accepted
                bound = read_bound(rx)
                rx.drain()
                assert rx.stats.accepted - before >= 1  # its first sample, on its first read
                assert rx.last_drain_bytes <= bound
        finally:
            for f in floods:
                f.close()


def test_slow_senders_holding_every_slot_give_way_to_a_headset() -> None:
    with tcp_receiver(max_connections=8) as rx:
        slow = [connect(rx) for _ in range(8)]
        try:
            drain_until(rx, lambda: rx.stats.connections == 8)
            for _ in range(3):  # one byte now and then: bytes, never a valid sample
                for s in slow:
                    s.sendall(b"x")
                drain_until(rx, lambda: False, timeout_s=0.05)
            with connect(rx) as headset:
                for seq in range(10):
                    headset.sendall(sample("right", seq))
                drain_until(rx, lambda: rx.stats.accepted - rx.stats.partial["landmarks_only"] >= 10)
                stats = rx.stats
                with connect(rx):  # another newcomer replaces a slow sender, never the headset
                    drain_until(rx, lambda: rx.stats.dropped["evicted"] >= 2)
                headset.sendall(sample("right", 10))
                drain_until(rx, lambda: rx.stats.accepted - rx.stats.partial["landmarks_only"] >= 11)
                assert rx.stats.accepted - rx.stats.partial["landmarks_only"] == 11
        finally:
            for s in slow:
                s.close()
    assert stats.dropped["connection_limit"] == 0 and stats.dropped["evicted"] == 1
    assert stats.connections == 8


_ITEM = st.one_of(
    st.tuples(st.just("valid"), st.just(0)),
    st.tuples(st.just("blank"), st.integers(1, 40)),
    st.tuples(st.just("long"), st.integers(4097, 30_000)),
    st.tuples(st.just("junk"), st.integers(1, 200)),
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(items=st.lists(_ITEM, min_size=1, max_size=30), cuts=st.lists(st.integers(1, 9000), max_size=20),
       spaces=st.sampled_from([b"", b" ", b"\t ", b"\r"]))
def test_framing_of_blank_long_junk_and_valid_lines_counts_everything_with_bounded_work(
    items: list[tuple[str, int]], cuts: list[int], spaces: bytes,
) -> None:
    stream = bytearray()
    valid = long = junk = 0
    lines: list[bytes] = []
    for kind, n in items:
        if kind == "valid":
            lines.append(json_line(valid))
            valid += 1
        elif kind == "blank":
            lines += [spaces + b"\n"] * n
        elif kind == "long":
            lines.append(b"x" * n + b"\n")
            long += 1
        else:
            lines.append(b"y" * n + b"\n")
            junk += 1
    for line in lines:
        stream += line
    # Blank lines beyond the first of each run are counted blank_line.
    expected_blank = 0
    run = 0
    for line in [*lines, b"end\n"]:
        if line.strip():
            expected_blank += max(run - 1, 0)
            run = 0
        else:
            run += 1
    limit = 8
    with tcp_receiver(max_datagrams_per_drain=limit) as rx:
        with connect(rx) as client:
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            at = read = 0
            for cut in cuts:  # written in pieces that split lines anywhere
                if at >= len(stream):
                    break
                client.sendall(bytes(stream[at:at + cut]))
                at += cut
                read += checked_drain(rx, limit)
            client.sendall(bytes(stream[at:]))
            while rx.stats.accepted + rx.stats.dropped_total < valid + long + junk + expected_blank:
                read += checked_drain(rx, limit)
        deadline = time.monotonic() + 10.0
        while (read < len(stream) or rx.stats.connections) and time.monotonic() < deadline:
            read += checked_drain(rx, limit)
        stats = rx.stats
    assert read == len(stream)  # every byte was read, none twice, within the bounds
    assert stats.accepted == valid
    assert stats.dropped["oversized"] == long
    assert stats.dropped["blank_line"] == expected_blank
    assert stats.dropped_total - stats.dropped["oversized"] - stats.dropped["blank_line"] == junk
    assert stats.received == stats.accepted + stats.dropped_total


def test_a_connection_evicted_in_the_drain_that_found_it_readable_is_never_read() -> None:
    with tcp_receiver(max_connections=1) as rx, connect(rx) as squatter:
        drain_until(rx, lambda: rx.stats.connections == 1)
        for _ in range(20):  # epoll's order varies: make the listener ready before the squatter's bytes, often
            newcomer = connect(rx)
            time.sleep(0.01)
            squatter.sendall(b"x")
            time.sleep(0.01)
            rx.drain()  # today: ValueError (Invalid file descriptor) from the control loop's drain
            squatter.close()
            squatter = newcomer
        assert rx.stats.dropped["evicted"] == 20
        squatter.close()
