"""Settings of the headset video stream (no media imports: the CLI and the session read them cheaply)."""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass, field

from vrimit_tui.errors import ConfigError
from vrimit_tui.headset.scene import RenderConfig

DEFAULT_VIDEO_PORT = 8765
"""Hand Tracking Streamer's video signaling port (its SDK's default)."""
CAMERA_MODES: tuple[str, ...] = ("head", "overview")
"""``head``: at the operator's head pose when there is one (else the overview); ``overview``: the fixed camera."""


@dataclass(frozen=True, slots=True)
class HeadsetVideoConfig:
    """Where the video signaling listens, whom it lets in, and what it renders."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_VIDEO_PORT
    """0 = any free port (tests)."""
    allow_sources: tuple[str, ...] = ()
    """Addresses or networks a headset may connect from; required to listen beyond loopback (the hand
    stream's rule; HTS cannot present a key on its video connection, so the allow-list is the only way)."""
    fps: float = 15.0
    """Frames rendered per second at most [Hz]: TinyRenderer on one core keeps up with this at 480×360."""
    render: RenderConfig = field(default_factory=RenderConfig)
    camera: str = "head"
    """The camera at start (``CAMERA_MODES``); a key in the app switches it."""
    overlay: bool = True
    adapt: bool = True
    """Render less while the engine is late (``headset.governor``); False: always ``fps``."""

    def __post_init__(self) -> None:
        try:
            loopback = self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            raise ConfigError(f"headset video host must be an IP address or localhost, got {self.host!r}") from None
        if type(self.port) is not int or not 0 <= self.port <= 65535:
            raise ConfigError(f"headset video port must be an integer in 0..65535, got {self.port!r}")
        object.__setattr__(self, "allow_sources", tuple(self.allow_sources))
        for source in self.allow_sources:
            try:
                ipaddress.ip_network(source, strict=False)
            except (TypeError, ValueError):
                raise ConfigError(f"allow-list entry {source!r} is not an IP address or network") from None
        if not loopback and not self.allow_sources:
            raise ConfigError(
                f"serving the headset video on {self.host} lets anyone on the network watch and "
                "start it: give an allow-list of headset addresses (--allow) or serve on 127.0.0.1 "
                "(with adb reverse over USB)"
            )
        if not (math.isfinite(self.fps) and 1.0 <= self.fps <= 60.0):
            raise ConfigError(f"headset video rate must be in [1, 60] fps, got {self.fps}")
        if self.camera not in CAMERA_MODES:
            raise ConfigError(f"camera must be one of {', '.join(CAMERA_MODES)}, got {self.camera!r}")

    def allows(self, host: str) -> bool:
        """Whether a client at ``host`` may connect (anyone over loopback-only listening)."""
        if not self.allow_sources:
            return True
        try:
            addr = ipaddress.ip_address(host.partition("%")[0])
        except ValueError:
            return False
        mapped = addr.ipv4_mapped if addr.version == 6 else None
        candidates = (addr,) if mapped is None else (addr, mapped)
        return any(a in ipaddress.ip_network(s, strict=False) for s in self.allow_sources for a in candidates)


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` too) or ``PORT`` alone (on 127.0.0.1)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    host = host.strip("[]") or "127.0.0.1"
    try:
        return host, int(port)
    except ValueError:
        raise ConfigError(f"headset video address must be HOST:PORT, got {text!r}") from None
