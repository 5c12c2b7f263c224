"""The live 3D viewer: a thread of its own polls telemetry snapshots at ≤ 30 Hz and redraws the scene.

It reads the same shared-memory snapshot the terminal draws (``snapshot()``, a copy under a sequence
lock), so the engine never waits for it: a page that connects, lags or closes changes nothing in the
loop. Start-up (the URDF's meshes load in seconds) happens on the thread too; a port in use or a
viser that will not start becomes ``notice``, one line, never an error of the app.
"""

from __future__ import annotations

import contextlib
import socket
import sys
import threading
import time
from collections.abc import Callable

from vrimit_tui.engine.telemetry import Telemetry
from vrimit_tui.viewer.config import ViewerConfig
from vrimit_tui.viewer.forward import AllowListForwarder


def quiet_viser() -> contextlib.AbstractContextManager[object]:
    """viser prints its banner and "Server stopped" on stdout, which is a command's JSON: send them to stderr."""
    return contextlib.redirect_stdout(sys.stderr)


def port_in_use(host: str, port: int) -> bool:
    """Whether something already listens on (``host``, ``port``) (never for port 0)."""
    if port == 0:
        return False
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


class LiveViewer:
    """``start()`` returns at once; ``url`` is set once the page is served, ``notice`` if it is not."""

    def __init__(self, config: ViewerConfig, snapshot: Callable[[], Telemetry], task: Callable[[], str],
                 workspace: tuple[tuple[float, ...], tuple[float, ...]]) -> None:
        self.config = config
        self._snapshot, self._task, self._workspace = snapshot, task, workspace
        self.url: str | None = None
        """Where the page is, once it is served."""
        self.notice: str | None = None
        """Why there is no viewer (one line), if there is none."""
        self.ready = threading.Event()
        """Set once the page is served or has failed to be (``url`` or ``notice``)."""
        self.frames = 0
        """Redraws so far."""
        self.last_telemetry: Telemetry | None = None
        """The snapshot drawn last."""
        self.lock = threading.Lock()
        """Held while a frame is drawn: hold it to read the scene and ``last_telemetry`` together."""
        self.scene = None
        self.server = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._forwarder: AllowListForwarder | None = None

    def start(self) -> None:
        c = self.config
        if port_in_use(c.host, c.port):
            self.notice = (f"3D viewer off: {c.host}:{c.port} is in use (--viewer HOST:PORT picks another, "
                           "--no-viewer turns it off)")
            self.ready.set()
            return
        self._thread = threading.Thread(target=self._run, name="vrimit-viewer", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        import viser

        from vrimit_tui.viewer.scene import ArmScene, load_urdf

        c = self.config
        urdf = load_urdf()
        if c.loopback:
            with quiet_viser():
                self.server = viser.ViserServer(host=c.host, port=c.port, verbose=False)
            port = self.server.get_port()
            self.url = ViewerConfig(host=c.host, port=port, rate_hz=c.rate_hz).url
        else:  # viser itself on loopback, the allow-list forwarder on the address asked for
            with quiet_viser():
                self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
            self._forwarder = AllowListForwarder((c.host, c.port), ("127.0.0.1", self.server.get_port()),
                                                 c.networks())
            self._forwarder.start()
            host = c.host if c.host not in ("0.0.0.0", "::") else socket.gethostname()
            self.url = f"http://{host}:{self._forwarder.port}"
        self.server.gui.configure_theme(show_logo=False)
        self.scene = ArmScene(self.server, urdf, self._workspace, trail_s=c.trail_s)

    def _run(self) -> None:
        try:
            self._serve()
        except Exception as exc:  # a viewer that cannot start must not take the app down
            self.notice = f"3D viewer off: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            self.ready.set()
            return
        self.ready.set()
        from vrimit_tui.viewer.scene import ViewFrame

        period = 1.0 / self.config.rate_hz
        last_ns = -1
        while not self._stop.is_set():
            start = time.monotonic()
            try:
                t = self._snapshot()
            except Exception:  # the engine is (re)starting: try again next period
                t = None
            if t is not None and t.t_ns != last_ns:
                last_ns = t.t_ns
                with self.lock, contextlib.suppress(Exception):  # one bad frame must not end the viewer
                    self.scene.update(ViewFrame.from_telemetry(t, self._task()))
                    self.last_telemetry = t
                    self.frames += 1
            self._stop.wait(max(0.0, period - (time.monotonic() - start)))

    def stop(self) -> None:
        """End the thread and the server (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self._forwarder is not None:
            self._forwarder.stop()
        if self.server is not None:
            with contextlib.suppress(Exception), quiet_viser():
                self.server.stop()
            self.server = None
