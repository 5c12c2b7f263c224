"""Where the 3D viewer listens and who may open it.

The viewer's page is read-only (keys stay in the terminal), but it shows what the operator does, so
it follows the hand stream's rule: it binds loopback unless told otherwise, and beyond loopback it
needs an allow-list of client networks, enforced by a forwarder in front of viser's own server.
"""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass

from vrimit_tui.errors import ConfigError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080


@dataclass(frozen=True, slots=True)
class ViewerConfig:
    """The viewer's address, its access rule and how often it redraws."""

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    """TCP port of the page and its websocket; 0 = one the OS picks (tests)."""
    allow: tuple[str, ...] = ()
    """Client networks (``10.0.0.0/8``, ``192.168.1.20``) that may connect when ``host`` is not loopback."""
    rate_hz: float = 30.0
    """Redraws per second at most [Hz]."""
    trail_s: float = 3.0
    """How long the TCP's trail is [s]."""

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"viewer port must be in [0, 65535], got {self.port}")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 30.0):
            raise ConfigError(f"viewer rate must be in [1, 30] Hz, got {self.rate_hz}")
        if not (math.isfinite(self.trail_s) and 0.0 <= self.trail_s <= 30.0):
            raise ConfigError(f"viewer trail must be in [0, 30] s, got {self.trail_s}")
        self.networks()  # a bad network is an error now, not when a client connects
        if not self.loopback and not self.allow:
            raise ConfigError(f"the viewer on {self.host} is reachable beyond this machine: give the client "
                              "networks that may open it with --viewer-allow NET[,NET…] (its page is read-only, "
                              "but it shows the session), or keep it on 127.0.0.1 and use ssh -L")

    @property
    def loopback(self) -> bool:
        """The viewer listens on a loopback address only."""
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return self.host == "localhost"

    def networks(self) -> list[ipaddress.IPv4Network | ipaddress.IPv6Network]:
        """The allow-list as networks (ConfigError for a bad entry)."""
        out = []
        for entry in self.allow:
            try:
                out.append(ipaddress.ip_network(entry.strip(), strict=False))
            except ValueError as exc:
                raise ConfigError(f"viewer allow-list entry {entry!r} is not an address or network") from exc
        return out

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"


def parse_viewer_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT``, ``PORT``) → (host, port); ConfigError otherwise."""
    host, sep, port = text.strip().rpartition(":")
    if not sep:
        host, port = "", text.strip()
    host = host.strip("[]") or DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise ConfigError(f"--viewer takes HOST:PORT, got {text!r}") from None
    if not 0 <= number <= 65535:
        raise ConfigError(f"--viewer port must be in [0, 65535], got {number}")
    return host, number
