"""Small text renderings the panels share: durations, limit bars, sparklines, percentiles.

Pure functions of their inputs (no clock, no Textual), so a panel rendered from a recorded
telemetry snapshot looks the same every time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from rich.text import Text

SPARK = "▁▂▃▄▅▆▇█"
WARN_FRACTION = 0.10
"""A joint within this fraction of its range from a limit is drawn in the warning colour …"""
DANGER_FRACTION = 0.03
"""… and within this fraction in the danger colour."""


HEADER_FRAME_COLUMNS = 18
"""Columns of the app's header that the title cannot use: the icon on the left, the clock's room on the right."""
LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")


def subtitle(task: str, transport: str, host: str, port: int, viewer_url: str | None, operator_phase: str | None,
             room: int) -> str:
    """The header's subtitle, shortened step by step until it fits ``room`` columns, so that the task, the
    port and the 3D view's address stay whole and the synthetic operator's phase is what a narrow terminal
    cuts: first the URL's ``http://``, then a loopback listen address's host, then the operator's label
    (``synthetic operator: waiting for r`` → ``operator: …`` → ``waiting for r``)."""
    listen = f"{transport} {host}:{port}"
    short_listen = f"{transport} :{port}" if host in LOOPBACK_HOSTS else listen
    short_url = viewer_url.removeprefix("http://") if viewer_url else None
    variants = ((listen, viewer_url, "synthetic operator: "), (listen, short_url, "synthetic operator: "),
                (short_listen, short_url, "synthetic operator: "), (short_listen, short_url, "operator: "),
                (short_listen, short_url, ""))
    for shown, url, label in variants:
        text = (f"{task} · {shown}" + (f" · 3D {url}" if url else "")
                + (f" · {label}{operator_phase}" if operator_phase else ""))
        if len(text) <= room:
            break
    return text


def duration(seconds: float | None) -> str:
    """``m:ss.s`` (``h:mm:ss`` past an hour); "–" for None or NaN."""
    if seconds is None or not math.isfinite(seconds):
        return "–"
    seconds = max(0.0, seconds)
    if seconds >= 3600:
        h, rest = divmod(int(seconds), 3600)
        return f"{h}:{rest // 60:02d}:{rest % 60:02d}"
    m, s = divmod(seconds, 60.0)
    return f"{int(m)}:{s:04.1f}"


def limit_level(value: float, lo: float, hi: float) -> int:
    """0 inside the comfortable range, 1 near a limit (warning), 2 at it (danger)."""
    span = hi - lo
    if not (math.isfinite(value) and span > 0):
        return 0
    margin = min(value - lo, hi - value) / span
    if margin <= DANGER_FRACTION:
        return 2
    return 1 if margin <= WARN_FRACTION else 0


LEVEL_STYLES = ("green", "yellow", "bold red")


def limit_bar(value: float, lo: float, hi: float, width: int, command: float | None = None,
              warn: bool = True) -> Text:
    """A track of ``width`` cells spanning [lo, hi] with ``●`` at ``value`` (and ``│`` at ``command``),
    coloured by how near ``value`` is to a limit (``warn``; a gripper lives at its limits)."""
    width = max(3, width)
    inner = width - 2
    cells = ["─"] * inner

    def at(v: float) -> int | None:
        if not math.isfinite(v) or hi <= lo:
            return None
        return min(inner - 1, max(0, int((v - lo) / (hi - lo) * inner)))

    c = at(command) if command is not None else None
    if c is not None:
        cells[c] = "│"
    v = at(value)
    if v is not None:
        cells[v] = "●"
    bar = Text("▕", style="dim")
    bar.append("".join(cells), style=LEVEL_STYLES[limit_level(value, lo, hi) if warn else 0])
    bar.append("▏", style="dim")
    return bar


def sparkline(values: Sequence[float] | np.ndarray, width: int, top: float | None = None) -> str:
    """The series cut into ``width`` buckets, each drawn by its maximum (spikes are what matter),
    scaled from 0 to ``top`` (default: the largest value)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0 or width <= 0:
        return ""
    buckets = np.array_split(v, min(width, v.size))
    peaks = np.array([b.max() for b in buckets])
    scale = top if top is not None and top > 0 else float(peaks.max())
    if scale <= 0:
        return SPARK[0] * len(peaks)
    idx = np.clip((peaks / scale * (len(SPARK) - 1)).round().astype(int), 0, len(SPARK) - 1)
    return "".join(SPARK[i] for i in idx)


def pct(values: np.ndarray, q: float) -> float:
    """Percentile ``q`` of the finite values; NaN when there are none."""
    v = values[np.isfinite(values)] if values.size else values
    return float(np.percentile(v, q)) if v.size else float("nan")


def number(value: float | None, fmt: str = "{:.0f}", none: str = "–") -> str:
    """``fmt`` of a finite value, else ``none``."""
    if value is None or not math.isfinite(value):
        return none
    return fmt.format(value)
