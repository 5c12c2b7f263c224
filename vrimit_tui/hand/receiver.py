"""The UDP hand-sample receiver: a non-blocking socket drained once per control tick, latest wins.

``drain()`` reads every pending datagram, decodes and validates it, drops stale sequence numbers,
unknown sources and (with a key) replayed signed datagrams, and returns the newest valid frame per
hand, so latency never builds up in a queue. Every drop is counted under its reason; nothing
that arrives can raise out of ``drain``.
``Intake`` holds what UDP and TCP (``hand/tcp.py``) share: the checks, the counters, the
statistics; ``open_receiver`` picks the transport the config names.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import logging
import math
import socket
import struct
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Final, Literal

from vrimit_tui.errors import ConfigError, PortInUseError, VrimitError
from vrimit_tui.hand.protocol import (
    DEFAULT_PORT,
    DROP_HINTS,
    DROP_REASONS,
    MAX_DATAGRAM_BYTES,
    MIN_KEY_BYTES,
    PARTIAL_KINDS,
    DecodeError,
    HtsWristMemory,
    binary_sample_ns,
    decode,
    split_hts_head,
)
from vrimit_tui.types import HandFrame, HeadPose

if TYPE_CHECKING:
    from vrimit_tui.hand.tcp import TcpReceiver

_log = logging.getLogger(__name__)

SEQ_RESTART_JUMP: Final = 1000
"""A sequence number this far below the last accepted one means the sender restarted (~8 s at 120 Hz)."""
RATE_WINDOW_NS: Final = 1_000_000_000
_RATE_MAX_PER_S = 8192  # the rate estimate saturates here; trackers send 30-120 per hand
_SEQ_STATE_PRUNE_AT = 256  # streams remembered before silent ones are forgotten
MAX_SKEW_LIMIT_S: Final = 60.0
"""Largest accepted ``max_skew_s``: beyond a minute the time stamp no longer bounds a replay usefully."""

# Linux's SO_TIMESTAMPNS (== SCM_TIMESTAMPNS) is 35 on every mainstream architecture; Python does not export it.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@ll")
# Linux's SO_RXQ_OVFL (40): each datagram carries the socket's running count of datagrams the kernel dropped.
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
_ANC_BYTES = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(4)


RECV_BUFFER_BYTES: Final = 64 * 1024
"""Requested SO_RCVBUF (Linux doubles it for bookkeeping)."""


@dataclass(frozen=True, slots=True)
class ReceiverConfig:
    """Where to listen and whom to trust."""

    host: str = "127.0.0.1"
    """Address to bind. Anything but loopback needs ``allow_sources`` or ``key``."""
    port: int = DEFAULT_PORT
    """Port (0 = any free port, for tests). 9000 is also Hand Tracking Streamer's UDP default (8000 its TCP one)."""
    transport: Literal["udp", "tcp"] = "udp"
    """UDP datagrams, or a TCP listener for newline-framed text (Hand Tracking Streamer, vrimit JSON)."""
    max_connections: int = 8
    """TCP: connections held open at once (HTS opens one per hand, plus short probes); more are refused."""
    allow_sources: tuple[str, ...] = ()
    """Source addresses or networks ("192.168.1.20", "10.0.0.0/24") accepted; empty = any."""
    key: bytes | None = None
    """Shared HMAC-SHA256 key: when set, only signed binary datagrams are accepted."""
    max_datagrams_per_drain: int = 256
    """Cap on datagrams read by one ``drain()``, so a flood cannot stall a control tick."""
    drain_budget_s: float = 0.0003
    """Stop reading once a ``drain()`` has spent this long [s]; the rest waits for the next tick.
    A flood of packets that take long to reject (big JSON) then costs each tick at most this."""
    seq_reset_after_s: float = 1.0
    """After this much silence a stream's sequence numbers start afresh (sender restart)."""
    max_skew_s: float = 2.0
    """With a key: a signed datagram's sample time (the sender's wall clock) must be within this of
    the receive time [s], or it is dropped as ``clock_skew``; it bounds how late a captured signed
    datagram can be played back (docs/protocol.md, "Replays")."""

    def __post_init__(self) -> None:
        try:
            loopback = self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            raise ConfigError(f"receiver host must be an IP address or localhost, got {self.host!r}") from None
        if type(self.port) is not int or not 0 <= self.port <= 65535:
            raise ConfigError(f"receiver port must be an integer in 0..65535, got {self.port!r}")
        if isinstance(self.allow_sources, str):
            raise ConfigError("allow_sources must be a tuple of addresses, not one string")
        object.__setattr__(self, "allow_sources", tuple(self.allow_sources))
        for source in self.allow_sources:
            try:
                ipaddress.ip_network(source, strict=False)
            except (TypeError, ValueError):
                raise ConfigError(f"allow_sources entry {source!r} is not an IP address or network") from None
        if self.key is not None and (not isinstance(self.key, bytes) or len(self.key) < MIN_KEY_BYTES):
            raise ConfigError(f"the receiver key must be at least {MIN_KEY_BYTES} bytes")
        if self.transport not in ("udp", "tcp"):
            raise ConfigError(f"receiver transport must be udp or tcp, got {self.transport!r}")
        if self.transport == "tcp" and self.key is not None:
            raise ConfigError("TCP carries text formats, which cannot be signed: drop the key and use an allow-list")
        if type(self.max_connections) is not int or not 1 <= self.max_connections <= 1024:
            raise ConfigError(f"max_connections must be an integer in 1..1024, got {self.max_connections!r}")
        if type(self.max_datagrams_per_drain) is not int or self.max_datagrams_per_drain < 1:
            raise ConfigError(f"max_datagrams_per_drain must be an integer >= 1, got {self.max_datagrams_per_drain!r}")
        if not (math.isfinite(self.drain_budget_s) and self.drain_budget_s > 0):
            raise ConfigError(f"drain_budget_s must be a finite number > 0, got {self.drain_budget_s}")
        if not (math.isfinite(self.seq_reset_after_s) and self.seq_reset_after_s > 0):
            raise ConfigError(f"seq_reset_after_s must be a finite number > 0, got {self.seq_reset_after_s}")
        if type(self.max_skew_s) not in (int, float) or not 0 < self.max_skew_s <= MAX_SKEW_LIMIT_S:
            raise ConfigError(f"max_skew_s must be a number in (0, {MAX_SKEW_LIMIT_S:g}] s, got {self.max_skew_s!r}")
        if not loopback and not self.allow_sources and self.key is None:
            raise ConfigError(
                f"listening on {self.host} accepts hand samples from the network: "
                "give an allow-list of source addresses or a shared key (or listen on 127.0.0.1)"
            )


@dataclass(slots=True)
class ReceiveBatch:
    """What one ``drain()`` produced."""

    latest: dict[str, HandFrame]
    """Newest valid frame per hand ("left"/"right") since the previous drain."""
    raw: list[tuple[int, bytes]] = field(default_factory=list)
    """Accepted datagrams with their receive time [ns], filled only while ``keep_raw`` is on."""


@dataclass(frozen=True, slots=True)
class ReceiverStats:
    """Counters since the receiver opened, and the current packet rate."""

    received: int
    accepted: int
    dropped: dict[str, int]
    """Drops by reason; every reason of ``DROP_REASONS`` is present."""
    packet_rate_hz: float
    """Accepted datagrams in the last second."""
    last_t_recv_ns: int | None
    """Receive time of the newest accepted datagram."""
    last_source: tuple[str, int] | None = None
    """(host, port) the newest accepted datagram came from: the headset or sender in use."""
    partial: dict[str, int] = field(default_factory=lambda: dict.fromkeys(PARTIAL_KINDS, 0))
    """Accepted half Hand Tracking Streamer samples by kind (``PARTIAL_KINDS``); also counted in ``accepted``."""
    connections: int = 0
    """Open TCP connections (always 0 over UDP)."""
    head_poses: int = 0
    """Accepted Hand Tracking Streamer head poses (also counted in ``accepted``, not in the packet rate)."""

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


def allows_everyone(allow_sources: tuple[str, ...]) -> str | None:
    """The allow-list entry that admits every address (``0.0.0.0/0``, ``::/0``), if any: an allow-list
    in name only, worth a warning."""
    for source in allow_sources:
        if ipaddress.ip_network(source, strict=False).prefixlen == 0:
            return source
    return None


def bind_error(transport: str, host: str, port: int, exc: OSError) -> ConfigError:
    """The configuration error a failed ``bind`` means, in words an operator can act on."""
    where = f"{transport.upper()} {host}:{port}"
    if exc.errno == errno.EADDRINUSE:
        return PortInUseError(f"{where} is already in use: is another vrimit or hand-tracking receiver running?")
    if exc.errno == errno.EADDRNOTAVAIL:
        return ConfigError(f"cannot listen on {where}: that address is not one of this machine's")
    if exc.errno == errno.EACCES:
        return ConfigError(f"cannot listen on {where}: permission denied (ports below 1024 need privileges)")
    return ConfigError(f"cannot listen on {where}: {exc.strerror or exc}")


class Intake:
    """What every transport shares: source and sequence checks, decoding, counters, statistics.

    A transport calls ``take`` for each datagram (or each assembled TCP sample) it reads.
    """

    def __init__(self, config: ReceiverConfig) -> None:
        self.config = c = config
        self.keep_raw = False
        """Fill ``ReceiveBatch.raw`` (the recorder turns this on while recording)."""
        self._budget_ns = round(c.drain_budget_s * 1e9)
        exact = set()
        networks = []
        for source in c.allow_sources:
            net = ipaddress.ip_network(source, strict=False)
            if net.num_addresses == 1:
                exact.add(str(net.network_address))
            else:
                networks.append(net)
        self._allow_exact = frozenset(exact)
        self._allow_networks = tuple(networks)
        self._filter = bool(c.allow_sources)
        self._reset_ns = int(c.seq_reset_after_s * 1e9)
        self._seq: dict[tuple[object, str], tuple[int, int]] = {}
        self._skew_ns = round(c.max_skew_s * 1e9)
        self._newest_signed_ns: dict[str, int] = {}
        """Per hand, the newest sample time [ns] of an accepted signed datagram, from any source."""
        self._wrists = HtsWristMemory()
        self.head: HeadPose | None = None
        """The newest Hand Tracking Streamer head pose (headset frame), from any transport; None before one."""
        self._heads = 0
        self._received = 0
        self._accepted = 0
        self._dropped = dict.fromkeys(DROP_REASONS, 0)
        self._partial = dict.fromkeys(PARTIAL_KINDS, 0)
        self._hinted: set[str] = set()
        self._accept_times: deque[int] = deque(maxlen=_RATE_MAX_PER_S)
        self._last_ns: int | None = None
        self._last_source: tuple[str, int] | None = None

    def _source_allowed(self, host: str) -> bool:
        if host in self._allow_exact:
            return True
        addr = ipaddress.ip_address(host.partition("%")[0])  # strip an IPv6 zone id
        # A dual-stack IPv6 socket reports IPv4 senders as ::ffff:a.b.c.d.
        mapped = addr.ipv4_mapped if addr.version == 6 else None
        if mapped is not None and str(mapped) in self._allow_exact:
            return True
        candidates = (addr,) if mapped is None else (addr, mapped)
        return any(a in net for net in self._allow_networks for a in candidates)

    def drop(self, reason: str) -> None:
        """Count one drop; the first of a reason the operator must fix on the sender is logged once."""
        self._dropped[reason] += 1
        if reason in DROP_HINTS and reason not in self._hinted:
            self._hinted.add(reason)
            _log.warning("vrimit: dropping hand samples (%s): %s", reason, DROP_HINTS[reason])

    def take(self, data: bytes, t_ns: int, source: tuple[str, int], latest: dict[str, HandFrame],
             raw: list[tuple[int, bytes]]) -> None:
        """Decode and check one datagram from ``source``; an accepted frame becomes the newest of its hand,
        an HTS head pose (alone or beside hand lines) the newest ``head``."""
        if self.config.key is None:  # with a key, text is refused unread (``decode``: missing_hmac)
            try:
                head, data = split_hts_head(data, t_ns)
            except DecodeError as exc:
                self.drop(exc.reason)
                return
            if head is not None:
                self.head = head
                self._heads += 1
                if not data:
                    self._accepted += 1
                    return
        try:
            frame = decode(data, t_ns, self.config.key, self._wrists)
        except DecodeError as exc:
            self.drop(exc.reason)
            return
        stream = (source, frame.hand)
        if frame.seq is not None and not self._fresh(stream, frame.seq, t_ns):
            self.drop("stale_seq")
            return
        if self.config.key is not None:  # with a key, everything that decodes is a signed binary datagram
            t_sample_ns = binary_sample_ns(data)
            newest_ns = self._newest_signed_ns.get(frame.hand)
            if newest_ns is not None and t_sample_ns <= newest_ns:
                self.drop("replayed")
                return
            if abs(t_sample_ns - t_ns) > self._skew_ns:
                self.drop("clock_skew")
                return
            self._newest_signed_ns[frame.hand] = t_sample_ns
        if frame.seq is not None:
            self._remember_seq(stream, frame.seq, t_ns)
        self._accepted += 1
        self._accept_times.append(t_ns)
        self._last_ns = t_ns
        self._last_source = source
        if frame.wire == "hts":
            self._wrists.remember(frame)
            if frame.partial is not None:
                self._partial[frame.partial] += 1
        latest[frame.hand] = frame
        if self.keep_raw:
            raw.append((t_ns, data))

    def _fresh(self, stream: tuple[object, str], seq: int, t_ns: int) -> bool:
        """Per (source, hand): accept increasing seq; after silence or a big jump back, start afresh."""
        last = self._seq.get(stream)
        if last is None:
            return True
        last_seq, last_ns = last
        return not (seq <= last_seq and t_ns - last_ns <= self._reset_ns and last_seq - seq < SEQ_RESTART_JUMP)

    def _remember_seq(self, stream: tuple[object, str], seq: int, t_ns: int) -> None:
        """Make ``seq`` the stream's last accepted one (only once every check has passed)."""
        if stream not in self._seq and len(self._seq) >= _SEQ_STATE_PRUNE_AT:
            # Forgetting a stream silent for longer than the reset time changes nothing: it would restart anyway.
            self._seq = {s: v for s, v in self._seq.items() if t_ns - v[1] <= self._reset_ns}
        self._seq[stream] = (seq, t_ns)

    def _packet_rate_hz(self) -> float:
        times = self._accept_times
        cutoff = time.time_ns() - RATE_WINDOW_NS
        while times and times[0] < cutoff:
            times.popleft()
        return len(times) * 1e9 / RATE_WINDOW_NS

    def counts(self) -> tuple[int, int, float, tuple[str, int] | None]:
        """(received, accepted, packet rate over the last second [Hz], last source): what the engine
        publishes every few ticks, without copying the drop tables as ``stats`` does."""
        return self._received, self._accepted, self._packet_rate_hz(), self._last_source

    @property
    def stats(self) -> ReceiverStats:
        """Counters and the packet rate over the last second (cheap: called from the control loop)."""
        return ReceiverStats(
            received=self._received, accepted=self._accepted, dropped=dict(self._dropped),
            packet_rate_hz=self._packet_rate_hz(), last_t_recv_ns=self._last_ns,
            last_source=self._last_source, partial=dict(self._partial), connections=self._connections(),
            head_poses=self._heads,
        )

    def _connections(self) -> int:
        return 0


class UdpReceiver(Intake):
    """Owns the UDP socket; ``drain()`` once per control tick. A context manager."""

    def __init__(self, config: ReceiverConfig | None = None) -> None:
        super().__init__(config or ReceiverConfig())
        c = self.config
        host = "127.0.0.1" if c.host == "localhost" else c.host
        family = socket.AF_INET6 if ipaddress.ip_address(host).version == 6 else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.bind((host, c.port))
        except OSError as exc:
            sock.close()
            raise bind_error("udp", host, c.port, exc) from None
        sock.setblocking(False)
        # A small kernel buffer bounds the backlog a flood can queue in front of the newest valid sample
        # (latest wins anyway); it still holds ~50 JSON hand samples, half a second at 90 Hz.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
        self.kernel_timestamps = False
        """True when receive times come from the kernel (SO_TIMESTAMPNS), else from ``time.time_ns()``."""
        if _SO_TIMESTAMPNS is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.kernel_timestamps = True
            except OSError:
                pass
        if _SO_RXQ_OVFL is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
        self._overflowed = 0
        self._sock: socket.socket | None = sock

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port): with port 0 in the config, the port the OS picked."""
        host, port = self._open().getsockname()[:2]
        return host, port

    def fileno(self) -> int:
        """The socket's descriptor, to wait on it with ``select`` when the caller wants to block."""
        return self._open().fileno()

    def _open(self) -> socket.socket:
        if self._sock is None:
            raise VrimitError("the UDP receiver is closed")
        return self._sock

    def drain(self) -> ReceiveBatch:
        """Read what is pending (up to ``max_datagrams_per_drain`` or ``drain_budget_s``): newest valid
        frame per hand."""
        sock = self._open()
        latest: dict[str, HandFrame] = {}
        raw: list[tuple[int, bytes]] = []
        give_up_ns = time.perf_counter_ns() + self._budget_ns
        for k in range(self.config.max_datagrams_per_drain):
            if k and time.perf_counter_ns() > give_up_ns:  # always read one: progress under any load
                break
            try:
                data, ancillary, _flags, addr = sock.recvmsg(MAX_DATAGRAM_BYTES + 1, _ANC_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            t_ns = 0
            for level, kind, payload in ancillary:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == _SO_TIMESTAMPNS and len(payload) == _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack(payload)
                    t_ns = sec * 1_000_000_000 + nsec
                elif kind == _SO_RXQ_OVFL and len(payload) >= 4:
                    self._count_overflow(int.from_bytes(payload[:4], sys.byteorder))
            if not t_ns:
                t_ns = time.time_ns()
            self._received += 1
            if self._filter and not self._source_allowed(addr[0]):
                self.drop("source_not_allowed")
                continue
            self.take(data, t_ns, addr[:2], latest, raw)
        return ReceiveBatch(latest, raw)

    def _count_overflow(self, total: int) -> None:
        """The kernel's running count of datagrams it dropped for a full buffer: count the new ones."""
        new = (total - self._overflowed) & 0xFFFFFFFF
        if new:
            self._overflowed = total
            self._received += new
            self._dropped["overflow"] += new

    def flush(self) -> int:
        """Discard every pending datagram unread and return how many: after a deliberate pause the
        backlog is history, not input (it would count as latency and replay old motion)."""
        sock = self._open()
        n = 0
        while True:
            try:
                sock.recv(MAX_DATAGRAM_BYTES + 1)
            except (BlockingIOError, InterruptedError):
                return n
            n += 1

    def close(self) -> None:
        """Close the socket; further ``drain()`` calls raise ``VrimitError``."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> UdpReceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_receiver(config: ReceiverConfig | None = None) -> UdpReceiver | TcpReceiver:
    """The receiver of the transport ``config`` names (UDP by default), bound and ready to drain."""
    config = config or ReceiverConfig()
    if config.transport == "tcp":
        from vrimit_tui.hand.tcp import TcpReceiver

        return TcpReceiver(config)
    return UdpReceiver(config)
