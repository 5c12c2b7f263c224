"""A TCP forwarder that admits only allow-listed clients: the viewer's door beyond loopback.

viser has no access control of its own, so beyond loopback it listens on 127.0.0.1 and this
forwards, byte for byte, the connections of clients whose address is in the allow-list; others are
closed at once and counted.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import threading


class AllowListForwarder:
    """Listens on ``listen`` (port 0: any free one, see ``port``) and forwards admitted clients to ``to``."""

    def __init__(self, listen: tuple[str, int], to: tuple[str, int],
                 networks: list[ipaddress.IPv4Network | ipaddress.IPv6Network]) -> None:
        self.listen, self.to, self.networks = listen, to, networks
        self.port = listen[1]
        self.refused = 0
        """Connections from addresses outside the allow-list."""
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: asyncio.Server | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="vrimit-viewer-door", daemon=True)

    def allowed(self, host: str) -> bool:
        try:
            address = ipaddress.ip_address(host.split("%")[0])
        except ValueError:
            return False
        if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
            address = address.ipv4_mapped
        return any(address in net for net in self.networks)

    def start(self) -> None:
        self._thread.start()
        self._ready.wait(10)
        if self._error is not None:
            raise self._error

    def _run(self) -> None:
        self._loop = loop = asyncio.new_event_loop()
        try:
            self._server = loop.run_until_complete(asyncio.start_server(self._client, *self.listen))
            self.port = self._server.sockets[0].getsockname()[1]
        except OSError as exc:
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        loop.run_forever()
        loop.close()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        if not peer or not self.allowed(peer[0]):
            self.refused += 1
            writer.close()
            return
        try:
            up_r, up_w = await asyncio.open_connection(*self.to)
        except OSError:
            writer.close()
            return

        async def pipe(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
            with contextlib.suppress(OSError, asyncio.CancelledError):
                while data := await r.read(65536):
                    w.write(data)
                    await w.drain()
            with contextlib.suppress(OSError):
                w.close()

        await asyncio.gather(pipe(reader, up_w), pipe(up_r, writer))

    def stop(self) -> None:
        loop = self._loop
        if loop is None or not loop.is_running():
            return

        def shut() -> None:
            if self._server is not None:
                self._server.close()
            for task in asyncio.all_tasks(loop):
                task.cancel()
            loop.call_soon(loop.stop)

        loop.call_soon_threadsafe(shut)
        self._thread.join(timeout=5)
