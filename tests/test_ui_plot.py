"""The terminal plot: bounded work however long the series, extremes kept, failures contained in the box."""

from __future__ import annotations

import numpy as np
from textual.app import App, ComposeResult

from vrimit_tui.ui.widgets.plot import PlotPanel, Series, downsample


def test_a_long_series_is_cut_to_two_points_a_bucket_keeping_its_extremes() -> None:
    x = np.arange(100_000, dtype=float)
    y = np.sin(x / 500.0)
    y[31_337] = 7.0  # a spike
    y[77_001] = -9.0
    xs, ys = downsample(x, y, 50)
    assert len(xs) <= 100 and np.all(np.diff(xs) > 0)
    assert ys.max() == 7.0 and ys.min() == -9.0
    short_x, short_y = downsample([0, 1, 2, np.nan], [1, 2, np.inf, 4], 50)
    assert short_x.tolist() == [0, 1] and short_y.tolist() == [1, 2], "non-finite points are dropped"


class _PlotApp(App[None]):
    def compose(self) -> ComposeResult:
        yield PlotPanel("test", id="plot")


async def test_a_plot_that_cannot_be_drawn_says_so_instead_of_crashing() -> None:
    app = _PlotApp()
    async with app.run_test(size=(60, 16)) as pilot:
        plot = app.query_one(PlotPanel)
        plot.plot([Series("ok", [0, 1, 2], [0.1, 0.5, 0.9])], x_label="epoch", y_range=(0, 1))
        await pilot.pause()
        assert "epoch" in plot.text and any(ord(c) > 0x2800 for c in plot.text)
        plot.plot([Series("bad", ["a", "b"], [1, 2])])
        await pilot.pause()
        assert plot.text.startswith("plot unavailable (ValueError")
        assert app.is_running
