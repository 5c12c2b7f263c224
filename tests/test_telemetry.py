"""Telemetry: what the engine writes is what a reader (in another process, via shared memory) sees."""

from __future__ import annotations

from multiprocessing.shared_memory import SharedMemory

import numpy as np

from vrimit_tui.engine.telemetry import RING, STAGES, TelemetryBuffer

REASONS = ("malformed", "stale_seq")


def test_scalars_rings_and_drops_round_trip_through_shared_memory() -> None:
    shm = SharedMemory(create=True, size=TelemetryBuffer.nbytes(REASONS))
    try:
        writer = TelemetryBuffer(REASONS, shm.buf)
        reader = TelemetryBuffer(REASONS, shm.buf)
        for k in range(10):
            writer.push_tick([1000 * (i + 1) for i in range(len(STAGES))], 9000 + k, 1_000_000, 100)
        writer.push_latency(800_000)
        writer.publish(tick=10, engaged=1.0, q_rad=np.arange(6.0), tcp_pos_m=np.array([0.3, 0.0, 0.2]))
        writer.publish_drops({"stale_seq": 4})
        snap = reader.snapshot()
        assert snap.tick == 10 and snap.engaged
        np.testing.assert_array_equal(snap.q_rad, np.arange(6.0))
        np.testing.assert_allclose(snap.tcp_pos_m, [0.3, 0.0, 0.2])
        assert snap.drops == {"malformed": 0, "stale_seq": 4}
        assert snap.stage_us["receive"].size == 10 and snap.stage_us["ik"][0] == 4.0
        assert snap.total_us[-1] == 9.009
        np.testing.assert_allclose(snap.latency_us, [800.0])
        assert snap.on_time_fraction == 1.0
        del writer, reader, snap
    finally:
        shm.close()
        shm.unlink()


def test_ring_keeps_the_newest_ticks_in_order() -> None:
    buf = TelemetryBuffer(REASONS)
    for k in range(RING + 5):
        buf.push_tick([0] * len(STAGES), k * 1000, 0, 0)
    buf.publish()
    total = buf.snapshot().total_us
    assert total.size == RING
    assert total[0] == 5.0 and total[-1] == RING + 4.0
    assert np.all(np.diff(total) == 1.0)


def test_the_sender_text_reads_back_as_last_published_through_its_cache() -> None:
    """The writer encodes the sender's address only when it changes: each change, a return to an old
    address, and publishes that leave it out must all read back right."""
    buf = TelemetryBuffer(REASONS)
    assert buf.snapshot().sender == ""
    buf.publish(sender="127.0.0.1:5555", tick=1)
    assert buf.snapshot().sender == "127.0.0.1:5555"
    buf.publish(tick=2)
    assert buf.snapshot().sender == "127.0.0.1:5555"
    buf.publish(sender="[::1]:6000", tick=3)
    assert (buf.snapshot().sender, buf.snapshot().tick) == ("[::1]:6000", 3)
    buf.publish(sender="127.0.0.1:5555", tick=4)
    assert buf.snapshot().sender == "127.0.0.1:5555"
    buf.publish(sender="", pair_count=7, success_now=float("nan"), q_rad=np.ones(6))
    snap = buf.snapshot()
    assert snap.sender == "" and snap.pair_count == 7 and snap.success_now is None
    np.testing.assert_array_equal(snap.q_rad, np.ones(6))
