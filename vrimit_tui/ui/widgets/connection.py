"""Connection panel: where the engine listens, who sends in which format, packet rate, and drops by reason."""

from __future__ import annotations

from rich.text import Text

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.hand.protocol import DROP_HINTS
from vrimit_tui.ui.widgets.hand import no_hand_hint
from vrimit_tui.ui.widgets.panel import Panel


class ConnectionPanel(Panel):
    """``listen`` is the engine's bound (host, port); only the drop reasons that occurred are listed."""

    min_interval_s = 0.5

    def __init__(self, listen: tuple[str, int], transport: str = "udp", *, id: str | None = None) -> None:
        super().__init__("Connection", id=id)
        self.listen = listen
        self.transport = transport

    def compose_text(self, t: Telemetry) -> Text:
        host, port = self.listen
        out = Text(f"listen {self.transport.upper()} {host}:{port}")
        if t.received == 0:
            out.append("\n")
            out.append_text(no_hand_hint(self.listen, self.transport))
            return out
        out.append(f"\nsender {t.sender or '–'}")
        out.append(f"\nformat {t.wire or '?'}  {t.packet_rate_hz:.0f} pkt/s")
        out.append(f"\nreceived {t.received}  accepted {t.accepted}")
        drops = [(reason, n) for reason, n in t.drops.items() if n]
        if drops:
            out.append("\ndropped ", style="yellow")
            out.append("  ".join(f"{reason} {n}" for reason, n in drops), style="yellow")
        else:
            out.append("\ndropped none", style="dim")
        for reason, _n in drops:
            if reason in DROP_HINTS:
                out.append(f"\n{DROP_HINTS[reason]}", style="bold yellow")
        return out
