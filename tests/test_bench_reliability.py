"""The reliability benches through the real CLI, small: ``bench fuzz`` with a few thousand bad datagrams at a
live engine and ``bench soak`` for 30 s. The invariants are asserted (the engine runs on, every datagram is
counted under a reason, every saved episode verifies, every fault kind was injected), never the timing;
the TCP and memory bounds are generous, and every ``targets`` boolean is recomputed from its figures."""

from __future__ import annotations

import json

from vrimit_tui.bench._mutations import FORMATS, MUTATIONS, RANDOM_KINDS
from vrimit_tui.bench.soak import FAULT_KINDS
from vrimit_tui.cli.main import main
from vrimit_tui.hand.protocol import DROP_REASONS


def _bench(capsys, *argv: str) -> dict:
    assert main(["bench", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_bench_fuzz_counts_every_bad_datagram_and_the_arm_follows_the_valid_stream(capsys) -> None:
    n = 3000
    result = _bench(capsys, "fuzz", "--datagrams", str(n), "--rate", "1000")
    sent, receiver, engine, tcp = result["datagrams"], result["receiver"], result["engine"], result["tcp"]

    # Every format and every way of damaging a packet was tried, and nothing failed to leave the socket.
    assert sent["bad_sent"] == n and sent["send_errors"] == 0 and sent["valid_sent"] > 300
    assert set(sent["by_format"]) == set(FORMATS) and all(v > 0 for v in sent["by_format"].values())
    assert set(sent["by_kind"]) == set(MUTATIONS) | set(RANDOM_KINDS)
    assert sum(sent["by_format_and_kind"].values()) == n

    # Everything sent arrived and is accepted or counted under a known reason, the reason the decoder gives.
    assert receiver["received"] == n + sent["valid_sent"]
    assert receiver["received"] == receiver["accepted"] + sum(receiver["dropped"].values())
    assert set(receiver["dropped"]) <= set(DROP_REASONS) and len(receiver["dropped"]) >= 6
    gap = receiver["decoder_minus_counted"]
    assert all(v >= 0 for v in gap.values()) and sum(gap.values()) <= receiver["dropped"].get("overflow", 0)

    # The loop ran throughout and after, engaged once, and the arm followed the valid stream under the fuzz.
    assert engine["error"] is None and engine["ticked_after_the_fuzz"] and engine["ticks"] > 1000
    assert engine["engage_count"] >= 1  # a sender stalled past the lost timeout on a busy machine re-engages
    assert tcp["samples_during_fuzz"] > 50 and tcp["reference_span_m"] > 0.05
    assert tcp["error_mm"]["max"] < 50.0  # generous: the 1 cm target is the bench's to report

    assert result["targets"] == {
        "engine_never_stopped": True,
        "received_equals_accepted_plus_drops": True,
        "every_datagram_sent_was_received_or_counted": True,
        "drops_match_the_decoder": True,
        "tcp_within_1_cm": tcp["error_mm"]["max"] <= 10.0,
        "arm_moved_in_reference": True,
    }


def test_bench_soak_30_s_saves_and_verifies_every_episode_under_every_fault(capsys) -> None:
    result = _bench(capsys, "soak", "--seconds", "30")
    faults, receiver, episodes, rss = result["faults"], result["receiver"], result["episodes"], result["rss"]

    assert set(faults["injected"]) == set(FAULT_KINDS) and faults["total"] >= len(FAULT_KINDS)
    assert faults["source_ports"] >= 3  # the first sender, a restart on a new port, a second sender
    assert faults["datagrams"]["garbage"] > 0 and faults["datagrams"]["silenced"] > 0
    assert receiver["received"] == receiver["accepted"] + sum(receiver["dropped"].values())
    assert result["engine"]["errors"] == [] and result["engine"]["ticks"] > 5000

    store = episodes["store"]
    assert episodes["saved"] >= 4 and episodes["save_errors"] == []
    assert store["episodes_in_store"] == episodes["saved"] == store["verified_by_checksum"]
    assert store["damaged"] == [] and store["read_back_problems"] == []

    assert len(rss["samples"]) >= 5 and rss["max_growth_after_warmup_mb"] < 128.0  # generous: timing-free
    minutes = result["on_time_per_minute"]
    assert minutes and all(m["engine_ticks"] > 0 and m["bare_ticks"] > 0 for m in minutes)

    assert result["targets"] == {
        "engine_never_stopped": True,
        "received_equals_accepted_plus_drops": True,
        "every_fault_kind_injected": True,
        "every_episode_saved": True,
        "every_episode_verified": True,
        "rss_flat_after_warmup": rss["max_growth_after_warmup_mb"] <= rss["bound_mb"],
        "engine_on_time_outside_saves_within_1_point_of_bare_every_minute": all(
            m["engine_on_time_outside_saves"] >= m["bare_on_time"] - 0.01 for m in minutes),
        "engine_on_time_with_saves_within_half_a_point_of_outside_saves_every_minute": all(
            m["engine_on_time"] >= m["engine_on_time_outside_saves"] - 0.005 for m in minutes),
        "largest_tick_gap_during_saves_at_most_5_ms": episodes["largest_tick_gap_during_save_ms"]["max"] <= 5.0,
    }
