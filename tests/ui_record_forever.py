"""Run the real app headless, start recording, say so, then wait to be killed (the SIGKILL test's subject)."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

from ui_helpers import app_config, wait_engaged, wait_until

from vrimit_tui.ui import make_app
from vrimit_tui.ui.keys import press_keys


async def main(store: Path) -> None:
    app = make_app(app_config(store))
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_engaged(pilot)
        await press_keys(pilot, "r")
        await wait_until(pilot, lambda: app.telemetry.pair_count >= 3, 30, "three pairs")
        print("RECORDING", flush=True)
        await asyncio.sleep(120)


if __name__ == "__main__":
    asyncio.run(main(Path(sys.argv[1])))
