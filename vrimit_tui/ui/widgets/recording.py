"""Recording panel: idle / recording / stopped, elapsed time and pairs, "saving…" while the engine's
writer has a save in flight, the task and its scene seed, whether the task counts as a success now,
and what the store holds."""

from __future__ import annotations

from rich.text import Text

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.session.session import StoreSummary
from vrimit_tui.ui.format import duration
from vrimit_tui.ui.widgets.panel import Panel


class RecordingPanel(Panel):
    """Telemetry gives the live state; ``task_name``, ``store`` and ``last_saved`` are set by the screen."""

    min_interval_s = 0.2

    def __init__(self, task: str, *, id: str | None = None) -> None:
        super().__init__("Recording", id=id)
        self.task_name = task
        self.store: StoreSummary | None = None
        self.last_saved: str = ""

    def compose_text(self, t: Telemetry) -> Text:
        out = Text()
        if t.recording:
            out.append("● REC ", style="bold red")
            out.append(f"{duration(t.recording_s)}  {t.pair_count} pairs", style="bold")
        elif t.has_episode:
            out.append("■ stopped ", style="bold yellow")
            out.append(f"{duration(t.recording_s)}  {t.pair_count} pairs", style="bold")
            out.append("  s saves · x discards", style="dim")
        else:
            out.append("idle", style="bold")
            out.append("  r records", style="dim")
        if t.saves_in_flight:
            out.append(f"  saving{f' {t.saves_in_flight}' if t.saves_in_flight > 1 else ''}…", style="bold cyan")
        if t.saves_held:
            out.append(f"\n{t.saves_held} unsaved (its save failed): back in memory after this one",
                       style="bold red")
        seed = "–" if t.episode_seed is None else str(t.episode_seed)
        out.append(f"\ntask {self.task_name}  seed {seed}  success now ")
        if t.success_now is None:
            out.append("–")
        else:
            out.append("yes" if t.success_now else "no", style="bold green" if t.success_now else "")
        s = self.store
        if s is not None:
            out.append(f"\nstore {s.path}", style="dim")
            if s.error:
                out.append(f"\n{s.error}", style="bold red")
            elif not s.exists:
                out.append("\nno episodes yet (created on first save)", style="dim")
            else:
                out.append(f"\n{s.kept} kept · {s.discarded} discarded")
        if self.last_saved:
            out.append(f"\nlast saved {self.last_saved}", style="green")
        return out
