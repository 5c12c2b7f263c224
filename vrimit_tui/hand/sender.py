"""Streams a synthetic hand over UDP (or TCP) at a fixed rate, with a tracker's noise and a network's faults.

Sample k is taken at schedule time k / rate (drift-free: a late send never shifts later samples)
and carries that time as its sample time. Tracking error comes from ``NoiseModel``; dropouts
remove runs of samples (their sequence numbers are spent, as on a lossy link); latency delays
each datagram, and jitter can reorder them. Given a seed, the datagrams are reproducible.

``fmt="hts"`` behaves as Hand Tracking Streamer does: ``rate_hz`` is the headset's tracking rate
and a frame is sent only if ``HTS_MIN_INTERVAL_S`` has passed since the last send (so 72 and 90 Hz
go out at their rate, 120 Hz at 60 Hz); over TCP each sample is its two lines, newline-terminated.
"""

from __future__ import annotations

import contextlib
import heapq
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Final, Literal, NamedTuple

import numpy as np

from vrimit_tui.errors import ConfigError, VrimitError
from vrimit_tui.hand.layout import JOINT_COUNT, Layout
from vrimit_tui.hand.noise import NoiseConfig, NoiseModel
from vrimit_tui.hand.protocol import CODECS, DEFAULT_PORT, MIN_KEY_BYTES, codec_named
from vrimit_tui.hand.synthetic import PATH_NAMES, HandPath, SyntheticHand, make_path
from vrimit_tui.types import Hand, HandFrame, WireFormat

HTS_MIN_INTERVAL_S: Final = 0.010
"""Hand Tracking Streamer sends a hand at most every 10 ms (``_frequency`` in HandLandmarkStreamer.cs)."""
_CONNECT_TIMEOUT_S = 0.5


@dataclass(frozen=True, slots=True)
class SenderConfig:
    """What to stream, where, and how badly."""

    target: tuple[str, int] = ("127.0.0.1", DEFAULT_PORT)
    """Receiver (host, port)."""
    transport: Literal["udp", "tcp"] = "udp"
    """UDP datagrams, or newline-framed lines over a TCP connection (reconnected when it breaks)."""
    fmt: WireFormat = "json"
    hts_debug: bool = False
    """HTS only: the labels of the app's debug option, with frame counter and sample time."""
    rate_hz: float = 90.0
    """Samples per second, in [30, 120] like a headset's hand tracking."""
    hand: Hand = "right"
    layout: Layout = "openxr26"
    """Joint layout of json/binary datagrams (HTS always sends its 21 landmarks)."""
    path: str = "circle"
    """Path name for ``make_path`` when no path object is given to the sender."""
    path_params: Mapping[str, Any] = field(default_factory=dict)
    center_m: tuple[float, float, float] | None = None
    """Path centre in the headset frame; None = where a standing operator's hand rests."""
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    dropout_prob: float = 0.0
    """Probability per sample that a dropout starts [0, 1]."""
    dropout_burst_s: float = 0.1
    """How long a dropout lasts: samples within it are not sent [s]."""
    latency_ms: float = 0.0
    """Delay between a sample's time and its send [ms]."""
    latency_jitter_ms: float = 0.0
    """Std of a half-normal extra delay per datagram [ms]; large values reorder datagrams."""
    key: bytes | None = None
    """HMAC key to sign binary datagrams."""
    duration_s: float | None = None
    """Stream this long; None = until ``stop()``."""
    seed: int | None = 0

    def __post_init__(self) -> None:
        host, port = self.target if isinstance(self.target, tuple) and len(self.target) == 2 else (None, None)
        if not isinstance(host, str) or type(port) is not int or not 1 <= port <= 65535:
            raise ConfigError(f"sender target must be (host, port) with port in 1..65535, got {self.target!r}")
        codec = codec_named(self.fmt)
        if self.transport not in ("udp", "tcp"):
            raise ConfigError(f"transport must be udp or tcp, got {self.transport!r}")
        if self.transport == "tcp" and not codec.tcp_framed:
            framed = " or ".join(c.name for c in CODECS if c.tcp_framed)
            raise ConfigError(f"TCP carries newline-framed text: use the {framed} format ({self.fmt} may hold a "
                              "newline)")
        if self.hts_debug and self.fmt != "hts":
            raise ConfigError("hts_debug applies to the hts format only")
        if not 30.0 <= self.rate_hz <= 120.0:
            raise ConfigError(f"send rate must be in [30, 120] Hz, got {self.rate_hz}")
        if self.hand not in ("left", "right"):
            raise ConfigError(f"hand must be 'left' or 'right', got {self.hand!r}")
        if self.layout not in JOINT_COUNT:
            raise ConfigError(f"layout must be 'openxr26' or 'mediapipe21', got {self.layout!r}")
        if self.path not in PATH_NAMES:
            raise ConfigError(f"unknown path {self.path!r}; choose one of {', '.join(PATH_NAMES)}")
        if not isinstance(self.noise, NoiseConfig):
            raise ConfigError("noise must be a NoiseConfig")
        if not 0.0 <= self.dropout_prob <= 1.0:
            raise ConfigError(f"dropout probability must be in [0, 1], got {self.dropout_prob}")
        for name in ("dropout_burst_s", "latency_ms", "latency_jitter_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {value}")
        if self.key is not None:
            if not codec.signable:
                signed = " or ".join(c.name for c in CODECS if c.signable)
                raise ConfigError(f"only the {signed} format can be signed; drop the key or use {signed}, "
                                  f"not {self.fmt}")
            if not isinstance(self.key, bytes) or len(self.key) < MIN_KEY_BYTES:
                raise ConfigError(f"the key must be at least {MIN_KEY_BYTES} bytes")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration must be a finite number of seconds > 0, got {self.duration_s}")


class Packet(NamedTuple):
    """One planned datagram."""

    send_at_s: float
    """When to send it, from the start of the stream [s]."""
    seq: int
    payload: bytes


class HandSender:
    """Streams ``path`` (default: ``make_path(config.path, ...)``) as the configured hand.

    ``run()`` blocks; ``start()`` runs it in a background thread, ``stop()``/``join()`` end it.
    As a context manager it starts on entry and stops and closes on exit.
    """

    def __init__(self, config: SenderConfig | None = None, path: HandPath | None = None) -> None:
        self.config = c = config or SenderConfig()
        self.path = path if path is not None else make_path(c.path, c.center_m, hand=c.hand, **c.path_params)
        self._hand = SyntheticHand(c.hand, c.layout)
        self._encode = self._encoder()
        host, port = c.target
        kind = socket.SOCK_STREAM if c.transport == "tcp" else socket.SOCK_DGRAM
        try:
            self._family, _, _, _, self._address = socket.getaddrinfo(host, port, type=kind)[0]
        except socket.gaierror as exc:
            raise ConfigError(f"cannot resolve sender target {host}:{port}: {exc.strerror}") from None
        self._sock: socket.socket | None = socket.socket(self._family, kind) if c.transport == "udp" else None
        if self._sock is not None:
            with contextlib.suppress(OSError):  # no route yet: sendto reports it per datagram
                # Connected, the socket hears the ICMP "port unreachable" of a host where nothing listens:
                # the next send fails with ECONNREFUSED (counted in ``refused``) instead of vanishing.
                self._sock.connect(self._address)
        self.connects = 0
        """TCP connections made (1 + reconnects)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.samples = 0
        """Samples taken so far (sent or dropped)."""
        self.sent = 0
        """Datagrams handed to the socket."""
        self.dropped = 0
        """Samples removed by simulated dropouts."""
        self.send_errors = 0
        """Samples the socket could not send (``refused`` among them)."""
        self.refused = 0
        """Sends that failed because the target said nothing listens there (ECONNREFUSED)."""
        self.last_send_error: str | None = None
        self.elapsed_s = 0.0
        self.muted = 0
        """Samples not sent because the sender was muted (``mute``)."""
        self._muted_until = -math.inf

    def _encoder(self) -> Callable[[HandFrame], bytes]:
        encode, key, debug = codec_named(self.config.fmt).encode, self.config.key, self.config.hts_debug
        end = b"\n" if self.config.transport == "tcp" else b""  # the config refused a format TCP cannot frame
        return lambda frame: encode(frame, key, debug) + end

    def packets(self, t0_s: float = 0.0) -> Iterator[Packet]:
        """The planned datagrams in send order; sample times are ``t0_s`` + schedule time.

        Deterministic for a given config, path and seed. Updates ``samples`` and ``dropped``.
        """
        c = self.config
        seeds = np.random.SeedSequence(c.seed).spawn(2)
        rng = np.random.default_rng(seeds[0])
        noise = NoiseModel(c.noise, seed=int(seeds[1].generate_state(1)[0]))
        period_s = 1.0 / c.rate_hz
        n_samples = math.inf if c.duration_s is None else math.floor(c.duration_s * c.rate_hz + 1e-9)
        latency_s, jitter_s = c.latency_ms * 1e-3, c.latency_jitter_ms * 1e-3
        in_flight: list[Packet] = []
        dropout_until_s = -math.inf
        min_interval_s = HTS_MIN_INTERVAL_S - 1e-9 if c.fmt == "hts" else 0.0
        last_sent_s = -math.inf
        k = 0
        while k < n_samples:
            t_s = k * period_s
            while in_flight and in_flight[0].send_at_s <= t_s:
                yield heapq.heappop(in_flight)
            if t_s - last_sent_s < min_interval_s:  # HTS skips a tracking frame this soon after a send
                k += 1
                continue
            last_sent_s = t_s
            self.samples += 1
            if t_s < dropout_until_s or (c.dropout_prob > 0 and rng.random() < c.dropout_prob):
                if t_s >= dropout_until_s:
                    dropout_until_s = t_s + c.dropout_burst_s
                self.dropped += 1
            else:
                pos_m, quat, pinch = self.path.sample(t_s)
                frame = self._hand.frame(pos_m, quat, pinch, seq=k, t_sample_s=t0_s + t_s)
                if not c.noise.is_zero:
                    frame.joints_m = noise.apply(t_s, frame.joints_m)
                delay_s = latency_s + (abs(float(rng.normal(0.0, jitter_s))) if jitter_s > 0 else 0.0)
                packet = Packet(t_s + delay_s, k, self._encode(frame))
                if delay_s == 0:
                    yield packet
                else:
                    heapq.heappush(in_flight, packet)
            k += 1
        while in_flight:
            yield heapq.heappop(in_flight)

    def run(self) -> None:
        """Stream until ``duration_s`` has passed (then the datagrams still in flight) or ``stop()``."""
        self._stop.clear()
        self._stream()

    def _stream(self) -> None:
        t0_mono = time.monotonic()
        try:
            for packet in self.packets(time.time()):
                wait_s = t0_mono + packet.send_at_s - time.monotonic()
                if (wait_s > 0 and self._stop.wait(wait_s)) or self._stop.is_set():
                    break
                if time.monotonic() < self._muted_until:
                    self.muted += 1
                    continue
                try:
                    self._send(packet.payload)
                    self.sent += 1
                except OSError as exc:  # an unreachable network should not end the stream: count it
                    self.send_errors += 1
                    self.refused += isinstance(exc, ConnectionRefusedError)
                    self.last_send_error = exc.strerror or str(exc)
        finally:
            self.elapsed_s = time.monotonic() - t0_mono

    def mute(self, seconds: float) -> None:
        """Send nothing for ``seconds`` from now, as a tracker that lost the hand does; the stream then
        goes on where its clock is (the samples in between are never sent)."""
        self._muted_until = time.monotonic() + seconds

    def _send(self, payload: bytes) -> None:
        if self.config.transport == "udp":
            assert self._sock is not None
            self._sock.sendto(payload, self._address)
            return
        if self._sock is None:  # (re)connect; a refused connect is one send error, retried at the next sample
            sock = socket.socket(self._family, socket.SOCK_STREAM)
            sock.settimeout(_CONNECT_TIMEOUT_S)
            try:
                sock.connect(self._address)
            except OSError:
                sock.close()
                raise
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # as HTS does: no Nagle delay
            self._sock = sock
            self.connects += 1
        try:
            self._sock.sendall(payload)
        except OSError:
            self._sock.close()
            self._sock = None
            raise

    def _stream_guarded(self) -> None:
        try:
            self._stream()
        except BaseException as exc:  # handed to join() in the caller's thread
            self._error = exc

    def start(self) -> None:
        """Stream in a background thread."""
        if self._thread is not None and self._thread.is_alive():
            raise VrimitError("the hand sender is already running")
        self._error = None
        self._stop.clear()  # here, not in the thread: a stop() right after start() must not be lost
        self._thread = threading.Thread(target=self._stream_guarded, name="vrimit-hand-sender", daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        """Ask the stream to end (datagrams still in flight are not sent) and wait for it."""
        self._stop.set()
        self.join()

    def join(self, timeout_s: float | None = None) -> None:
        """Wait for the background stream to end; re-raises what ended it, if anything."""
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def close(self) -> None:
        """Stop streaming and release the socket."""
        try:
            self.stop()
        finally:
            if self._sock is not None:
                self._sock.close()
                self._sock = None

    def __enter__(self) -> HandSender:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
