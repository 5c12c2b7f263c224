"""The UDP receiver and the synthetic sender over real loopback sockets, and ``vrimit send``."""

from __future__ import annotations

import json
import select
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from vrimit_tui.cli.main import main
from vrimit_tui.errors import ConfigError, VrimitError
from vrimit_tui.hand.noise import NoiseConfig
from vrimit_tui.hand.protocol import (
    BINARY_HEADER,
    DROP_REASONS,
    decode,
    encode_binary,
    encode_hts,
    encode_json,
)
from vrimit_tui.hand.receiver import ReceiveBatch, ReceiverConfig, UdpReceiver
from vrimit_tui.hand.sender import HandSender, SenderConfig
from vrimit_tui.hand.synthetic import NATURAL_WRIST_QUAT_XYZW, SyntheticHand
from vrimit_tui.types import HandFrame

KEY = b"loopback-test-key-0123456789"
HAND = {side: SyntheticHand(side) for side in ("right", "left")}


def frame(seq: int, hand: str = "right", pinch: float = 0.0, t_s: float | None = None) -> HandFrame:
    t_sample_s = 10.0 + seq if t_s is None else t_s
    return HAND[hand].frame((0.15, 1.1, -0.4), NATURAL_WRIST_QUAT_XYZW[hand], pinch, seq=seq, t_sample_s=t_sample_s)


def signed(seq: int, hand: str = "right", t_s: float | None = None, key: bytes = KEY) -> bytes:
    """A signed binary datagram stamped, as a signing sender does, with the wall clock (now unless ``t_s``)."""
    return encode_binary(frame(seq, hand, t_s=time.time() if t_s is None else t_s), key)


@pytest.fixture
def client() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield sock
    sock.close()


def receiver(**kwargs: object) -> UdpReceiver:
    return UdpReceiver(ReceiverConfig(port=0, **kwargs))


def send_all(sock: socket.socket, rx: UdpReceiver, datagrams: list[bytes]) -> None:
    for datagram in datagrams:
        sock.sendto(datagram, rx.address)


def drain_until(rx: UdpReceiver, received: int, timeout_s: float = 2.0) -> ReceiveBatch:
    """Drain (merging batches) until the receiver has seen ``received`` datagrams in total."""
    latest: dict[str, HandFrame] = {}
    raw: list[tuple[int, bytes]] = []
    deadline = time.monotonic() + timeout_s
    while True:
        batch = rx.drain()
        latest.update(batch.latest)
        raw.extend(batch.raw)
        if rx.stats.received >= received or time.monotonic() > deadline:
            return ReceiveBatch(latest, raw)
        select.select([rx], [], [], 0.05)


def test_each_format_is_accepted(client: socket.socket) -> None:
    with receiver() as rx:
        send_all(client, rx, [encode_json(frame(1)), encode_binary(frame(2)), encode_hts(frame(3, "left"))])
        batch = drain_until(rx, 3)
        assert rx.stats.accepted == 3
        assert batch.latest["right"].wire == "binary" and batch.latest["right"].seq == 2
        assert batch.latest["left"].wire == "hts" and batch.latest["left"].seq is None
    with receiver(key=KEY) as rx:
        send_all(client, rx, [signed(1)])
        assert drain_until(rx, 1).latest["right"].seq == 1


def test_garbage_flood_is_counted_while_valid_samples_pass(client: socket.socket) -> None:
    rng = np.random.default_rng(0)
    nan_frame = frame(100, t_s=time.time())
    nan_frame.joints_m[3, 1] = np.nan
    short = bytearray(signed(101))
    short[7] = 20  # n_joints
    garbage = {
        "bad_magic": [rng.bytes(200) for _ in range(5)],
        "non_finite": [encode_binary(nan_frame, KEY)],
        "joint_count": [bytes(short)],
        "oversized": [b"\x00" * 9000],
        "bad_hmac": [signed(102, key=b"not-the-key-at-all!")],
        "missing_hmac": [encode_json(frame(103)), encode_binary(frame(104))],
        "stale_seq": [signed(3)],  # sent after seq 5 was accepted
        "truncated": [signed(105)[:30]],
        "malformed": [signed(106) + b"x"],
    }
    with receiver(key=KEY) as rx:
        valid = [signed(seq) for seq in range(1, 6)]
        sent = 0
        for i, datagram in enumerate(valid):
            send_all(client, rx, [datagram])
            sent += 1
            if i == 4:
                for datagrams in garbage.values():
                    send_all(client, rx, datagrams)
                    sent += len(datagrams)
        send_all(client, rx, [signed(6)])
        batch = drain_until(rx, sent + 1)
        stats = rx.stats
        assert batch.latest["right"].seq == 6
        assert stats.received == sent + 1 and stats.accepted == 6
        assert set(stats.dropped) == set(DROP_REASONS)
        for reason, datagrams in garbage.items():
            assert stats.dropped[reason] == len(datagrams), reason
        assert stats.dropped["source_not_allowed"] == 0
        assert stats.dropped_total == stats.received - stats.accepted
        # The engine's per-publish counters (no copy of the drop tables) agree with the full statistics.
        received, accepted, rate_hz, source = rx.counts()
        assert (received, accepted, source) == (stats.received, stats.accepted, stats.last_source)
        assert rate_hz == pytest.approx(stats.packet_rate_hz, abs=1.0)


def test_latest_wins_and_raw_only_when_asked(client: socket.socket) -> None:
    with receiver() as rx:
        send_all(client, rx, [encode_json(frame(seq)) for seq in range(1, 6)])
        batch = drain_until(rx, 5)
        assert batch.latest["right"].seq == 5 and batch.raw == []
        rx.keep_raw = True
        datagrams = [encode_binary(frame(seq, "left")) for seq in range(1, 4)] + [encode_json(frame(9))]
        t_before_ns = time.time_ns()
        send_all(client, rx, datagrams)
        batch = drain_until(rx, 9)
        t_after_ns = time.time_ns()
        assert batch.latest["left"].seq == 3 and batch.latest["right"].seq == 9
        assert [data for _, data in batch.raw] == datagrams
        for t_ns, data in batch.raw:
            assert t_before_ns <= t_ns <= t_after_ns
            assert decode(data, t_ns).t_recv_ns == t_ns
        assert rx.drain().latest == {}  # nothing left: the next tick starts empty


def test_receive_time_is_the_kernel_time_stamp(client: socket.socket) -> None:
    with receiver() as rx:
        assert rx.kernel_timestamps  # Linux
        t_send_ns = time.time_ns()
        send_all(client, rx, [encode_json(frame(1))])
        time.sleep(0.05)
        t_drain_ns = time.time_ns()
        got = drain_until(rx, 1).latest["right"]
        # Stamped on arrival, not when drained 50 ms later.
        assert t_send_ns <= got.t_recv_ns < t_drain_ns


def test_sequence_rules(client: socket.socket) -> None:
    with receiver(seq_reset_after_s=0.5) as rx:
        def accepted_after(seq: int, sock: socket.socket = client) -> bool:
            before = rx.stats.accepted
            sock.sendto(encode_binary(frame(seq)), rx.address)
            drain_until(rx, rx.stats.received + 1)
            return rx.stats.accepted == before + 1

        assert accepted_after(10)
        assert not accepted_after(10)  # repeated
        assert not accepted_after(9)  # reordered, late
        assert accepted_after(11)
        assert accepted_after(5000)
        assert accepted_after(2)  # jumped back by thousands: the sender restarted
        assert not accepted_after(1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            assert accepted_after(1, other)  # another source is another stream
        time.sleep(0.6)
        assert accepted_after(1)  # silent longer than seq_reset_after_s
        hts = encode_hts(frame(0))
        send_all(client, rx, [hts, hts])  # no sequence number: both count
        drain_until(rx, rx.stats.received + 2)
        assert rx.stats.dropped["stale_seq"] == 3


def test_signed_replays_are_refused(client: socket.socket) -> None:
    """A captured signed datagram is refused however it comes back; a live signed stream is accepted."""
    with receiver(key=KEY, seq_reset_after_s=0.2) as rx:
        rx.keep_raw = True
        config = SenderConfig(target=rx.address, fmt="binary", rate_hz=100.0, duration_s=0.3, path="line", key=KEY)
        with HandSender(config) as sender:
            sender.join()
        live = drain_until(rx, 30)
        assert rx.stats.accepted == sender.sent == 30  # the live signed stream
        captured = [data for _, data in live.raw]
        assert len(captured) == 30

        def dropped_as(datagram: bytes, sock: socket.socket = client) -> str | None:
            before = rx.stats
            sock.sendto(datagram, rx.address)
            drain_until(rx, before.received + 1)
            after = rx.stats
            grew = [r for r in after.dropped if after.dropped[r] > before.dropped[r]]
            assert len(grew) + after.accepted - before.accepted == 1
            return grew[0] if grew else None

        time.sleep(0.3)  # silence beyond seq_reset_after_s: the sequence rule alone would take it again
        assert dropped_as(captured[-1]) == "replayed"
        assert dropped_as(captured[5]) == "replayed"
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:  # a new port is a new seq stream
            assert dropped_as(captured[-1], other) == "replayed"
            assert dropped_as(captured[0], other) == "replayed"
        assert dropped_as(signed(10_000, t_s=time.time() - 10.0)) == "replayed"  # never seen, older than accepted
        assert dropped_as(signed(10_001, t_s=time.time() + 10.0)) == "clock_skew"  # stamped in the future
        assert dropped_as(signed(10_002)) is None  # the sender goes on: accepted
        assert dropped_as(signed(10_002)) == "stale_seq"  # a duplicate on its own port stays a stale seq
        assert dropped_as(signed(9, "left", t_s=time.time() - 10.0)) == "clock_skew"  # nothing newer accepted
        assert dropped_as(signed(10, "left", t_s=time.time() - 1.0)) is None  # each hand has its own newest
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as restarted:  # a restarted sender: seq from 0
            assert dropped_as(signed(0), restarted) is None
        stats = rx.stats
        assert (stats.dropped["replayed"], stats.dropped["clock_skew"], stats.dropped["stale_seq"]) == (5, 2, 1)
        assert stats.received == stats.accepted + stats.dropped_total
    # A receiver that has seen nothing (restarted) takes a captured datagram only within max_skew_s of its stamp.
    t0 = time.time()
    fresh_capture = [signed(1, t_s=t0), signed(2, t_s=t0 + 0.01)]
    with receiver(key=KEY, max_skew_s=0.5) as rx:
        send_all(client, rx, fresh_capture[:1])
        drain_until(rx, 1)
        time.sleep(max(0.0, t0 + 0.6 - time.time()))
        send_all(client, rx, fresh_capture[1:])
        drain_until(rx, 2)
        assert rx.stats.accepted == 1 and rx.stats.dropped["clock_skew"] == 1


def test_unsigned_streams_keep_the_sequence_rule_only(client: socket.socket) -> None:
    """Without a key nothing is authenticated, so the time rule does not apply (stamps on any clock work)."""
    with receiver(seq_reset_after_s=0.2) as rx:
        old = encode_binary(frame(5, t_s=1.0))
        send_all(client, rx, [old])
        drain_until(rx, 1)
        time.sleep(0.3)
        send_all(client, rx, [old])
        drain_until(rx, 2)
        assert rx.stats.accepted == 2 and rx.stats.dropped["replayed"] == rx.stats.dropped["clock_skew"] == 0


def test_allow_list(client: socket.socket) -> None:
    with receiver(allow_sources=("127.0.0.2", "127.0.1.0/24")) as rx:
        send_all(client, rx, [encode_json(frame(1))])
        drain_until(rx, 1)
        assert rx.stats.dropped["source_not_allowed"] == 1 and rx.stats.accepted == 0
        for source in ("127.0.0.2", "127.0.1.7"):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as trusted:
                trusted.bind((source, 0))
                trusted.sendto(encode_json(frame(2)), rx.address)
        batch = drain_until(rx, 3)
        assert rx.stats.accepted == 2 and batch.latest["right"].seq == 2


def test_listening_beyond_loopback_needs_allow_list_or_key() -> None:
    with pytest.raises(ConfigError, match="allow-list"):
        UdpReceiver(ReceiverConfig(host="0.0.0.0", port=0))
    with UdpReceiver(ReceiverConfig(host="0.0.0.0", port=0, key=KEY)) as rx:
        assert rx.address[0] == "0.0.0.0" and rx.address[1] > 0
    ReceiverConfig(host="0.0.0.0", allow_sources=("192.168.1.20",))
    ReceiverConfig(host="::1")
    for bad in ({"host": "example.org"}, {"port": 70000}, {"port": True}, {"allow_sources": "10.0.0.1"},
                {"allow_sources": ("10.0.0.300",)}, {"key": b"short"}, {"key": "a-str-key-of-some-length"},
                {"max_datagrams_per_drain": 0}, {"seq_reset_after_s": float("nan")}, {"max_skew_s": 0.0},
                {"max_skew_s": float("inf")}, {"max_skew_s": 61.0}, {"max_skew_s": True}):
        with pytest.raises(ConfigError):
            ReceiverConfig(**bad)


def test_port_in_use_is_a_config_error() -> None:
    with receiver() as first, pytest.raises(ConfigError, match="already in use"):
        UdpReceiver(ReceiverConfig(port=first.address[1]))


def test_drain_cap_stats_and_close(client: socket.socket) -> None:
    rx = receiver(max_datagrams_per_drain=3, drain_budget_s=1.0)
    stats = rx.stats
    assert (stats.received, stats.accepted, stats.packet_rate_hz, stats.last_t_recv_ns) == (0, 0, 0.0, None)
    assert set(stats.dropped) == set(DROP_REASONS) and not any(stats.dropped.values())
    send_all(client, rx, [encode_json(frame(seq)) for seq in range(1, 6)])
    select.select([rx], [], [], 1.0)
    time.sleep(0.01)
    assert rx.drain().latest["right"].seq == 3  # capped: a flood cannot stall one tick
    assert rx.drain().latest["right"].seq == 5
    assert rx.stats.packet_rate_hz == 5.0 and rx.stats.last_t_recv_ns is not None
    rx.close()
    rx.close()
    with pytest.raises(VrimitError, match="closed"):
        rx.drain()


def test_drain_time_budget_leaves_the_rest_for_the_next_tick(client: socket.socket) -> None:
    rx = receiver(drain_budget_s=1e-9)
    send_all(client, rx, [encode_json(frame(seq)) for seq in range(1, 4)])
    select.select([rx], [], [], 1.0)
    time.sleep(0.01)
    assert [rx.drain().latest["right"].seq for _ in range(3)] == [1, 2, 3]  # one per drain, none lost
    assert rx.drain().latest == {}
    rx.close()


def test_flush_discards_the_backlog(client: socket.socket) -> None:
    rx = receiver()
    send_all(client, rx, [encode_json(frame(seq)) for seq in range(1, 6)])
    select.select([rx], [], [], 1.0)
    time.sleep(0.01)
    assert rx.flush() == 5
    assert rx.drain().latest == {}
    rx.close()


# -- the sender -----------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["json", "binary", "hts"])
def test_sender_streams_every_format_end_to_end(fmt: str) -> None:
    key = KEY if fmt == "binary" else None
    with receiver(key=key) as rx:
        config = SenderConfig(target=rx.address, fmt=fmt, rate_hz=120.0, duration_s=0.25, path="pick", key=key,
                              noise=NoiseConfig(white_std_m=0.002))
        sender = HandSender(config)
        sender.run()
        sender.close()
        sent = 15 if fmt == "hts" else 30  # HTS sends a hand at most every 10 ms: every other 120 Hz frame
        batch = drain_until(rx, sent)
        assert sender.samples == sender.sent == sent and sender.send_errors == 0
        assert rx.stats.accepted == sent
        got = batch.latest["right"]
        assert got.wire == fmt and got.layout == ("mediapipe21" if fmt == "hts" else "openxr26")
        if fmt != "hts":
            assert got.seq == sent - 1
            assert got.t_recv_ns * 1e-9 >= got.t_sample_s  # sample time is the schedule time, before sending
        np.testing.assert_allclose(got.joints_m[0 if fmt == "hts" else 1], (0.15, 1.1, -0.4), atol=0.02)


def test_sender_in_background_with_latency() -> None:
    with receiver() as rx:
        config = SenderConfig(target=rx.address, rate_hz=100.0, latency_ms=30.0, path="still", hand="left")
        with HandSender(config) as sender:
            deadline = time.monotonic() + 2.0
            while rx.stats.accepted < 10 and time.monotonic() < deadline:
                for got in rx.drain().latest.values():
                    assert got.hand == "left"
                    assert got.t_recv_ns * 1e-9 - got.t_sample_s >= 0.029  # never earlier than the latency
                select.select([rx], [], [], 0.05)
            assert sender.running
        assert not sender.running and rx.stats.accepted >= 10


def test_sender_plan_is_deterministic_with_dropouts_and_jitter() -> None:
    def plan(seed: int, **kwargs: object) -> tuple[HandSender, list]:
        config = SenderConfig(rate_hz=100.0, duration_s=2.0, seed=seed, noise=NoiseConfig(white_std_m=0.003), **kwargs)
        sender = HandSender(config)
        packets = list(sender.packets())
        sender.close()
        return sender, packets

    a, packets_a = plan(1, dropout_prob=0.05, dropout_burst_s=0.05, latency_ms=20.0, latency_jitter_ms=15.0)
    _, packets_b = plan(1, dropout_prob=0.05, dropout_burst_s=0.05, latency_ms=20.0, latency_jitter_ms=15.0)
    _, packets_c = plan(2, dropout_prob=0.05, dropout_burst_s=0.05, latency_ms=20.0, latency_jitter_ms=15.0)
    assert packets_a == packets_b and packets_a != packets_c
    assert a.samples == 200 and a.dropped > 0 and len(packets_a) == a.samples - a.dropped
    seqs = [p.seq for p in packets_a]
    missing = sorted(set(range(200)) - set(seqs))
    runs = np.split(np.array(missing), np.flatnonzero(np.diff(missing) > 1) + 1)
    assert all(len(run) >= 5 for run in runs[:-1])  # a 50 ms dropout at 100 Hz removes 5 samples in a row
    send_times = [p.send_at_s for p in packets_a]
    assert send_times == sorted(send_times)
    assert all(p.send_at_s >= p.seq / 100.0 + 0.02 for p in packets_a)
    assert seqs != sorted(seqs)  # 15 ms jitter on a 10 ms period reorders some datagrams


def test_sender_config_validation() -> None:
    for bad in ({"rate_hz": 10.0}, {"fmt": "xml"}, {"hand": "both"}, {"dropout_prob": 1.5}, {"latency_ms": -1.0},
                {"key": KEY}, {"fmt": "binary", "key": b"short"}, {"duration_s": 0.0}, {"target": ("127.0.0.1", 0)},
                {"path": "spiral"}, {"layout": "vive"}):
        with pytest.raises(ConfigError):
            SenderConfig(**bad)


# -- vrimit send ------------------------------------------------------------------------------------


def test_vrimit_send_json_summary(capsys: pytest.CaptureFixture[str]) -> None:
    with receiver() as rx:
        host, port = rx.address
        status = main(["send", "--to", f"{host}:{port}", "--format", "binary", "--rate", "60", "--duration", "0.2",
                       "--noise-mm", "1", "--path", "line", "--json"])
        assert status == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["sent"] == summary["samples"] == 12 and summary["format"] == "binary"
        drain_until(rx, 12)
        assert rx.stats.accepted == 12


def test_vrimit_send_signs_with_a_key_file(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    key_file = tmp_path / "key"
    key_file.write_bytes(KEY + b"\n")
    with receiver(key=KEY) as rx:
        host, port = rx.address
        args = ["send", "--to", f"{host}:{port}", "--rate", "60", "--duration", "0.1", "--key-file", str(key_file)]
        assert main([*args, "--format", "binary"]) == 0
        assert "sent 6 of 6 samples (binary)" in capsys.readouterr().out
        assert main([*args, "--format", "json"]) == 2  # a key needs the binary format
        assert "only the binary format can be signed" in capsys.readouterr().err
        drain_until(rx, 6)
        assert rx.stats.accepted == 6


def test_vrimit_send_takes_the_key_from_the_environment(tmp_path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    key_file = tmp_path / "key"
    key_file.write_bytes(KEY)
    with receiver(key=KEY) as rx:
        host, port = rx.address
        args = ["send", "--to", f"{host}:{port}", "--rate", "60", "--duration", "0.1", "--format", "binary"]
        monkeypatch.setenv("VRIMIT_KEY_FILE", str(key_file))
        assert main(args) == 0
        monkeypatch.delenv("VRIMIT_KEY_FILE")
        monkeypatch.setenv("VRIMIT_KEY", KEY.decode())
        assert main(args) == 0
        drain_until(rx, 12)
        stats = rx.stats
        assert stats.accepted == 12 and stats.dropped["replayed"] == stats.dropped["clock_skew"] == 0
        capsys.readouterr()
        assert main([*args[:-2], "--format", "json"]) == 2
        assert "a key is configured (VRIMIT_KEY)" in capsys.readouterr().err
        monkeypatch.setenv("VRIMIT_KEY", "short")
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "VRIMIT_KEY holds 5 bytes; a shared key needs at least 16" in err and "Traceback" not in err


@pytest.mark.parametrize("command", [["send"], ["engine", "--headless"]])
def test_a_key_on_the_command_line_is_refused_without_echoing_it(command: list[str],
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    secret = "do-not-print-this-secret-0123"
    for args in (["--key", secret], [f"--key={secret}"]):  # --key is not taken as short for --key-file
        with pytest.raises(SystemExit) as info:
            main([*command, *args])
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert "never given on the command line" in err and "VRIMIT_KEY" in err and secret not in err


@pytest.mark.parametrize("args", [["--rate", "500"], ["--to", "nowhere"], ["--noise-mm", "-1"],
                                  ["--path", "spiral"], ["--format", "xml"], ["--dropout-prob", "2"]])
def test_vrimit_send_bad_values_exit_2(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["send", *args])
    assert info.value.code == 2
    assert "error" in capsys.readouterr().err


def test_binary_datagram_fields_on_the_wire() -> None:
    datagram = encode_binary(frame(7))
    magic, layout, hand, flags, n, seq, t_ns = BINARY_HEADER.unpack_from(datagram)
    assert (magic, layout, hand, flags, n, seq, t_ns) == (b"VRH1", 0, 1, 0, 26, 7, 17_000_000_000)
    assert struct.unpack_from("<3f", datagram, 20) == pytest.approx(tuple(frame(7).joints_m[0]), abs=1e-6)


@pytest.mark.engine
@pytest.mark.subprocess
def test_the_engines_synthetic_hand_signs_with_the_engines_key(tmp_path) -> None:
    """`vrimit engine --key-file K --synthetic` streams signed datagrams the engine accepts; the key
    reaches the sender through a private file it removes afterwards, never through its arguments."""
    key_file = tmp_path / "key"
    key_file.write_bytes(b"a-shared-key-of-32-bytes-exactly")
    before = set(Path(tempfile.gettempdir()).glob("vrimit-key-*"))
    out = subprocess.run(
        [sys.executable, "-m", "vrimit_tui", "engine", "--headless", "--duration", "2", "--synthetic", "line",
         "--json", "--listen", "127.0.0.1:0", "--key-file", str(key_file)],
        capture_output=True, text=True, timeout=120,
    )
    assert out.returncode == 0, out.stderr
    packets = json.loads(out.stdout)["packets"]
    assert packets["accepted"] > 50 and packets["accepted"] == packets["received"]
    assert set(Path(tempfile.gettempdir()).glob("vrimit-key-*")) == before
