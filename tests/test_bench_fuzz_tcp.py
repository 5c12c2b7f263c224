"""``vrimit bench fuzz --transport tcp`` through the real CLI, small: blank-line and slow-sender clients beside
a headset's HTS stream. Invariants only (the engine runs on, the headset is served, the blank lines are
counted, the drain's lines and bytes stay bounded); its timing figures are the bench's to report."""

from __future__ import annotations

import json

from vrimit_tui.cli.main import main


def test_bench_fuzz_tcp_serves_the_headset_beside_blank_line_and_slow_attackers(capsys) -> None:
    assert main(["bench", "fuzz", "--transport", "tcp", "--seconds", "6", "--blank-attackers", "1",
                 "--slow-attackers", "8"]) == 0
    result = json.loads(capsys.readouterr().out)
    attacked, reference = result["attacked"], result["reference"]
    assert attacked["error"] is None and reference["error"] is None
    assert reference["dropped"] == {} and reference["headset_accepted"] == reference["headset_sent"] > 300
    # Nine attackers for eight slots: they replace each other, never the headset, which sent valid samples.
    assert attacked["dropped"]["evicted"] >= 1 and attacked["dropped"].get("connection_limit", 0) == 0
    assert attacked["headset_connects"] == 1 and attacked["headset_accepted"] == attacked["headset_sent"]
    assert attacked["max_lines_per_drain"] <= 256
    # Only the headset earned its slot: 64 KiB from it, a sample's worth from each of the other seven.
    assert 0 < attacked["max_bytes_per_drain"] <= 65536 + 7 * 4096
    assert attacked["attacker_bytes_sent"] > 0 and attacked["sender_cpu_s"] > 0 and attacked["engine_cpu_s"] > 0
    assert result["tcp"]["samples"] > 10
    targets = result["targets"]
    assert targets["engine_never_stopped"] and targets["headset_served"] and targets["drain_work_within_limit"]
    assert targets["drain_bytes_within_bound"] and "control" not in result
    assert targets["received_equals_accepted_plus_line_drops"]
