"""Hand and clutch panel: tracked or lost (and for how long), the clutch, the pinch and the gripper command.

Until the first datagram arrives it says what to point at the listen address instead.
"""

from __future__ import annotations

import ipaddress

from rich.text import Text

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.ui.format import duration, number
from vrimit_tui.ui.widgets.panel import Panel


def no_hand_hint(listen: tuple[str, int], transport: str = "udp") -> Text:
    """What to point at ``listen`` (host, port over ``transport``) when nothing has arrived yet."""
    host, port = listen
    scheme = "tcp://" if transport == "tcp" else ""
    out = Text("No hand samples yet.\n", style="bold yellow")
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if loopback:
        out.append(f"Try: vrimit send --to {scheme}{host}:{port}\n")
        if transport == "tcp":
            out.append(f"A headset on USB: adb reverse tcp:{port} tcp:{port}", style="dim")
        else:
            out.append("A headset needs vrimit --listen 0.0.0.0:9000 --allow QUEST_IP", style="dim")
    else:
        out.append(f"Point Hand Tracking Streamer at this machine, {transport.upper()} port {port}\n")
        out.append(f"or: vrimit send --to {scheme}THIS_IP:{port}", style="dim")
    return out


class HandPanel(Panel):
    """Reads the clutch and tracking state of a snapshot; ``listen`` is the engine's bound address."""

    min_interval_s = 0.2

    def __init__(self, listen: tuple[str, int], transport: str = "udp", *, id: str | None = None) -> None:
        super().__init__("Hand", id=id)
        self.listen = listen
        self.transport = transport

    def compose_text(self, t: Telemetry) -> Text:
        if t.received == 0:
            return no_hand_hint(self.listen, self.transport)
        age = t.hand_age_s
        out = Text()
        if t.tracked:
            out.append("● tracked", style="bold green")
            out.append(f"  {t.packet_rate_hz:.0f}/s", style="dim")
        else:
            out.append("○ LOST", style="bold red")
            out.append(f" {duration(age)} since last" if age is not None else " (no sample yet)", style="red")
        out.append("\n")
        if t.engaged:
            out.append("ENGAGED", style="bold cyan")
            out.append("  e releases", style="dim")
        else:
            out.append("released", style="yellow")
            out.append("  e engages", style="dim")
        pinch_cm = None if t.pinch_m is None else 100 * t.pinch_m
        if t.tracked and not t.fingers_tracked:
            out.append(f"\nfingers lost: grip holds {100 * t.gripper_cmd:.0f}%", style="yellow")
        else:
            out.append(f"\npinch {number(pinch_cm, '{:.1f}')} cm → grip {100 * t.gripper_cmd:.0f}% open")
        return out
