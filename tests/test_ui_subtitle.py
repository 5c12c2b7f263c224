"""The header's subtitle at 80 columns: the task, the port and the 3D view's whole address before the synthetic
operator's phase (the URL was cut at 80 columns, `3D http://127.0.0.1:808…`, and the phase never showed)."""

from __future__ import annotations

from vrimit_tui.ui.format import HEADER_FRAME_COLUMNS, subtitle

ROOM_AT_80 = 80 - HEADER_FRAME_COLUMNS - len("vrimit — ")


def test_at_80_columns_reach_shows_everything_the_operator_needs_whole() -> None:
    text = subtitle("reach", "UDP", "127.0.0.1", 9000, "http://127.0.0.1:8080", "waiting for r", ROOM_AT_80)
    assert text == "reach · UDP :9000 · 3D 127.0.0.1:8080 · waiting for r" and len(text) <= ROOM_AT_80


def test_a_wide_terminal_gets_the_subtitle_in_full() -> None:
    text = subtitle("reach", "UDP", "127.0.0.1", 9000, "http://127.0.0.1:8080", "waiting for r", 200)
    assert text == "reach · UDP 127.0.0.1:9000 · 3D http://127.0.0.1:8080 · synthetic operator: waiting for r"


def test_at_80_columns_the_url_and_port_stay_whole_and_only_the_phase_can_be_cut() -> None:
    text = subtitle("pick_place", "UDP", "127.0.0.1", 9000, "http://127.0.0.1:8080", "waiting for r", ROOM_AT_80)
    assert text == "pick_place · UDP :9000 · 3D 127.0.0.1:8080 · waiting for r"
    shown = text[:ROOM_AT_80]
    assert "UDP :9000" in shown and "3D 127.0.0.1:8080" in shown


def test_only_what_is_needed_is_shortened() -> None:
    assert subtitle("reach", "UDP", "127.0.0.1", 9000, "http://127.0.0.1:8080", None, ROOM_AT_80) == (
        "reach · UDP 127.0.0.1:9000 · 3D http://127.0.0.1:8080")  # fits as it is
    text = subtitle("pick_place", "UDP", "127.0.0.1", 9000, "http://127.0.0.1:8080", None, ROOM_AT_80)
    assert text == "pick_place · UDP 127.0.0.1:9000 · 3D 127.0.0.1:8080"
    assert subtitle("reach", "TCP", "0.0.0.0", 8000, None, None, 10) == "reach · TCP 0.0.0.0:8000"  # not loopback
