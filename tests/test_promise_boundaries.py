"""docs/protocol.md's sequence rule at its boundary: a stream starts afresh when ``seq`` is "at least 1000
below the last accepted one (a restarted sender, or the binary format's u32 wrap-around)". The receiver test
jumps back by thousands, which any threshold up to 4998 lets through; here the rule's own number decides
(999 below is stale, 1000 below a restart) and the u32 wrap happens on the wire."""

from __future__ import annotations

import select
import socket

from vrimit_tui.hand.protocol import encode_binary
from vrimit_tui.hand.receiver import SEQ_RESTART_JUMP, ReceiverConfig, UdpReceiver
from vrimit_tui.hand.synthetic import NATURAL_WRIST_QUAT_XYZW, SyntheticHand
from vrimit_tui.waiting import wait_for

HAND = SyntheticHand("right")


def _datagram(seq: int) -> bytes:
    return encode_binary(HAND.frame((0.15, 1.1, -0.4), NATURAL_WRIST_QUAT_XYZW["right"], 0.0, seq=seq,
                                    t_sample_s=10.0))


def _accepted(rx: UdpReceiver, sock: socket.socket, seq: int) -> bool:
    before_received, before_accepted = rx.stats.received, rx.stats.accepted
    sock.sendto(_datagram(seq), rx.address)

    def arrived() -> bool:
        rx.drain()
        select.select([rx], [], [], 0.01)
        return rx.stats.received > before_received

    wait_for(arrived, 5.0, f"datagram seq {seq} to arrive")
    return rx.stats.accepted == before_accepted + 1


def test_a_stream_restarts_at_exactly_the_documented_jump_back_and_across_the_u32_wrap() -> None:
    assert SEQ_RESTART_JUMP == 1000, "docs/protocol.md promises 1000"
    with UdpReceiver(ReceiverConfig(port=0, seq_reset_after_s=60.0)) as rx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        assert _accepted(rx, sock, 5000)
        assert not _accepted(rx, sock, 5000 - 999), "999 below is a late datagram, not a restart"
        assert _accepted(rx, sock, 5000 - 1000), "1000 below is a restarted sender"
        assert _accepted(rx, sock, 2**32 - 1)
        assert not _accepted(rx, sock, 2**32 - 2)
        assert _accepted(rx, sock, 0), "the u32 counter wrapped: the stream goes on"
        assert _accepted(rx, sock, 1)
