"""Connection panel: where the engine listens, who sends in which format, packet rate, and drops by reason."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rich.text import Text

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.hand.protocol import DROP_HINTS
from vrimit_tui.ui.widgets.hand import no_hand_hint
from vrimit_tui.ui.widgets.panel import Panel


class ConnectionPanel(Panel):
    """``listen`` is the engine's bound (host, port); only the drop reasons that occurred are listed."""

    min_interval_s = 0.5

    def __init__(self, listen: tuple[str, int], transport: str = "udp", *, id: str | None = None,
                 video: Callable[[], dict[str, Any] | None] | None = None) -> None:
        super().__init__("Connection", id=id)
        self.listen = listen
        self.transport = transport
        self.video = video
        """The headset video's statistics (``TeleopSession.video_stats``), or None without a headset view."""

    def compose_text(self, t: Telemetry) -> Text:
        host, port = self.listen
        out = Text(f"listen {self.transport.upper()} {host}:{port}")
        stats = self.video() if self.video is not None else None
        if stats is not None:
            out.append("\n")
            out.append_text(video_line(stats))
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


def video_line(stats: dict[str, Any]) -> Text:
    """One line on the headset video: off and why, waiting on its port, or its client, fps and frame age."""
    if stats.get("notice") == "starting":
        return Text("headset video starting…", style="dim")
    if "notice" in stats:
        return Text(f"headset video off: {stats['notice']}", style="yellow")
    if not stats.get("client"):
        return Text(f"headset video :{stats.get('port')} waiting for HTS", style="dim")
    age = stats.get("age_ms_p50", float("nan"))
    age_text = f"{age:.0f} ms" if age == age else "–"
    cap, most = stats.get("fps_cap", 0.0), stats.get("fps_max", 0.0)
    cut = f" (loop late: cap {cap:.0f})" if 0 < cap < most else ""
    return Text(f"headset {stats['client']} {stats.get('state', '')} {stats.get('fps', 0):.0f} fps{cut} "
                f"age {age_text} [{stats.get('camera') or '–'}]")
