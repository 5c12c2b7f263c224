"""The TCP hand-sample receiver: a non-blocking listener for newline-framed text, drained per tick.

Hand Tracking Streamer connects to the PC over TCP (wired through ``adb reverse`` to
127.0.0.1:8000, or wireless) and writes each sample as ``<Side> wrist:, …`` and ``<Side>
landmarks:, …`` lines. ``TcpReceiver`` pairs those lines per connection and hand into the datagram
the UDP path decodes, so both transports share decoding, checks, counters and raw recording
(``Intake``). vrimit JSON samples, one per line, work too; the binary format does not (its bytes
may hold a newline).

Bounded and non-blocking: one ``select(0)`` per drain; at most ``max_connections`` connections. A
slot is held by valid samples only: with every slot taken, a newcomer replaces (``evicted``) the
connection that sent no valid sample for ``IDLE_EVICT_S`` (one that never sent one first, the oldest
first), else it is refused (``connection_limit``); so neither a half-open connection a headset left
behind nor clients trickling bytes keep a reconnecting headset out. Each drain reads a connection at
most once: ``READ_CAP_BYTES`` if it earned its slot (a valid sample within ``IDLE_EVICT_S``), else
``UNEARNED_READ_BYTES`` (a sample's worth) and that at most once per ``UNEARNED_READ_EVERY_S``, so a
flood waits in the kernel, whose full buffers stop its sender (``last_drain_bytes``). A line longer
than ``MAX_DATAGRAM_BYTES`` is discarded as it arrives (``oversized``), so no connection buffers more
than ``READ_CAP_BYTES``; a run of blank lines is skipped in one step, each beyond the first counted
``blank_line``. Every line examined, blank runs and overlong tails included, counts against the
per-drain limit (``max_datagrams_per_drain``, ``last_drain_work``), as does the time budget; the rest
waits for the next tick.
"""

from __future__ import annotations

import errno
import ipaddress
import re
import selectors
import socket
import time
from dataclasses import dataclass, field
from typing import Final

from vrimit_tui.errors import VrimitError
from vrimit_tui.hand.protocol import MAX_DATAGRAM_BYTES
from vrimit_tui.hand.receiver import Intake, ReceiveBatch, ReceiverConfig, bind_error
from vrimit_tui.types import HandFrame

READ_CAP_BYTES: Final = 64 * 1024
"""A connection's unprocessed bytes are read from the kernel only while fewer than this are held, and one
that earned its slot is read at most this much per drain."""
UNEARNED_READ_BYTES: Final = MAX_DATAGRAM_BYTES
"""A connection that has not earned its slot (no valid sample within ``IDLE_EVICT_S``) is read at most this
much at a time: a sample's worth, so a new headset's first sample gets in on its first read."""
UNEARNED_READ_EVERY_S: Final = 0.01
"""... and at most once this often [s] (400 KB/s, more than any headset's stream needs at 100 Hz): the rest
of a flood waits in the kernel, whose full buffers stop its sender (TCP flow control), whatever the tick rate."""
PAIR_WAIT_S: Final = 0.005
"""A wrist line whose landmarks line has not come this long after it is taken as a wrist-only sample [s]
(HTS writes both lines in one write, so they normally arrive together)."""
IDLE_EVICT_S: Final = 1.0
"""With every slot taken, a connection that sent no valid sample this long [s] gives its slot to a new one."""
ACCEPT_BACKLOG: Final = 1024
"""The listen queue (the kernel may cap it at ``net.core.somaxconn``). A burst of connects beyond it is not
refused but lost in the kernel: with SYN cookies the client's handshake completes while the listener drops
its last ACK, and a client that then sends nothing is never seen. Deep enough for a burst of a thousand, so
every connect is counted (accepted, ``evicted`` or ``connection_limit``) and a headset connecting during a
flood is queued rather than left to its retransmits; drains still accept at most 16 each."""
_ACCEPTS_PER_DRAIN = 16
_PAIR_LABEL = re.compile(rb"\s*(Right|Left) (wrist|landmarks)(?: \| f = (\d+) \| t = \d+)?:")
_NOT_BLANK = re.compile(rb"[^ \t\r\n\x0b\x0c]")
_BLANK_SCAN = 64
"""Bytes the regular expression looks through for the end of a blank run; past them a translation table
(C speed, about ten times faster per byte) finds it."""
_BLANK_TABLE = bytes(0 if b in b" \t\r\n\x0b\x0c" else 1 for b in range(256))


@dataclass(slots=True)
class _Connection:
    """One accepted client: its socket, unprocessed bytes, and wrist lines waiting for their landmarks."""

    sock: socket.socket
    peer: tuple[str, int]
    last_active_ns: int
    buf: bytearray = field(default_factory=bytearray)
    t_read_ns: int = 0
    """Receive time of the bytes in ``buf`` (when they were read)."""
    skipping: bool = False
    """Inside an overlong line: discard until its newline."""
    closed: bool = False
    """The peer closed (or reset) the connection; it goes once its buffered lines are processed."""
    pending: dict[bytes, tuple[bytes, int, bytes | None]] = field(default_factory=dict)
    """Per side (b"Right"/b"Left"): the wrist line, its receive time and frame id, waiting for landmarks."""
    accepted_ns: int = 0
    """When the connection was accepted (``time.time_ns()``)."""
    last_valid_ns: int = 0
    """When a sample from it was last accepted (0: never). Only valid samples hold a slot."""
    valid: int = 0
    """Samples from it that were accepted."""
    in_blank_run: bool = False
    """The blank lines skipped last reached the end of the buffer: the run may go on in the next read."""
    next_read_ns: int = 0
    """While it has not earned its slot: not read again before this (``time.time_ns()``)."""


class TcpReceiver(Intake):
    """Owns the listening socket and its connections; ``drain()`` once per control tick. A context manager."""

    def __init__(self, config: ReceiverConfig | None = None) -> None:
        super().__init__(config or ReceiverConfig(transport="tcp"))
        c = self.config
        host = "127.0.0.1" if c.host == "localhost" else c.host
        family = socket.AF_INET6 if ipaddress.ip_address(host).version == 6 else socket.AF_INET
        listener = socket.socket(family, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((host, c.port))
            listener.listen(ACCEPT_BACKLOG)
        except OSError as exc:
            listener.close()
            raise bind_error("tcp", host, c.port, exc) from None
        listener.setblocking(False)
        self.kernel_timestamps = False
        """Always False: TCP bytes carry the time they were read (``time.time_ns()``)."""
        self._listener: socket.socket | None = listener
        self._selector = selectors.DefaultSelector()
        self._selector.register(listener, selectors.EVENT_READ, None)
        self._conns: dict[int, _Connection] = {}
        self._pair_wait_ns = round(PAIR_WAIT_S * 1e9)
        self._idle_evict_ns = round(IDLE_EVICT_S * 1e9)
        self._unearned_every_ns = round(UNEARNED_READ_EVERY_S * 1e9)
        self._turn = 0
        """Counts drains: which connection of each group goes first."""
        self.last_drain_work = 0
        """Lines (and runs of blank lines) the last ``drain()`` examined: never more than
        ``max_datagrams_per_drain``, whatever the clients send."""
        self.last_drain_bytes = 0
        """Bytes the last ``drain()`` read from its connections: at most ``READ_CAP_BYTES`` from each that
        earned its slot and ``UNEARNED_READ_BYTES`` from each other (that one at most once per
        ``UNEARNED_READ_EVERY_S``), whatever the clients send."""

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port): with port 0 in the config, the port the OS picked."""
        host, port = self._open().getsockname()[:2]
        return host, port

    def fileno(self) -> int:
        """A descriptor that is readable when a connection or data is pending (the selector's)."""
        self._open()
        return self._selector.fileno()

    def _open(self) -> socket.socket:
        if self._listener is None:
            raise VrimitError("the TCP receiver is closed")
        return self._listener

    def _connections(self) -> int:
        return len(self._conns)

    def drain(self) -> ReceiveBatch:
        """Accept and read what is pending, then decode complete samples (up to ``max_datagrams_per_drain``
        or ``drain_budget_s``): newest valid frame per hand."""
        self._open()
        latest: dict[str, HandFrame] = {}
        raw: list[tuple[int, bytes]] = []
        give_up_ns = time.perf_counter_ns() + self._budget_ns
        readable: list[_Connection] = []
        for key, _events in self._selector.select(0):
            if key.data is None:
                self._accept(give_up_ns)
            else:
                readable.append(key.data)
        now_ns = time.time_ns()
        self._turn += 1
        read = 0
        for conn in self._served_order(readable, now_ns):
            if self._earned(conn, now_ns):
                read += self._read(conn, READ_CAP_BYTES)
            elif now_ns >= conn.next_read_ns and time.perf_counter_ns() <= give_up_ns:
                # (else its bytes wait in the kernel for a later tick: select is level-triggered)
                n = self._read(conn, UNEARNED_READ_BYTES)
                if n:
                    conn.next_read_ns = now_ns + self._unearned_every_ns
                read += n
        self.last_drain_bytes = read
        # Only connections holding something have work: idle ones cost a drain nothing.
        conns = self._served_order([c for c in self._conns.values() if c.buf or c.pending or c.closed], now_ns)
        remaining = self.config.max_datagrams_per_drain
        for conn in conns:
            if remaining > 0 and time.perf_counter_ns() <= give_up_ns:
                remaining -= self._process(conn, latest, raw, remaining, give_up_ns)
        self.last_drain_work = self.config.max_datagrams_per_drain - remaining
        for conn in conns:
            self._expire_pending(conn, latest, raw)
            if conn.closed and not conn.buf:
                self._close_connection(conn)
        return ReceiveBatch(latest, raw)

    def _earned(self, conn: _Connection, now_ns: int) -> bool:
        """Whether ``conn`` sent a valid sample within ``IDLE_EVICT_S``: such connections are served first."""
        return conn.last_valid_ns != 0 and now_ns - conn.last_valid_ns < self._idle_evict_ns

    def _served_order(self, conns: list[_Connection], now_ns: int) -> list[_Connection]:
        """``conns`` in the order a drain serves them: those that earned their slot first, so clients that send
        no valid sample cannot spend the budget before the headset's turn; within each group a different one
        first each tick, so a flood on one cannot starve the others."""
        if conns:
            k = self._turn % len(conns)
            conns = conns[k:] + conns[:k]
        return sorted(conns, key=lambda c: not self._earned(c, now_ns))

    def _accept(self, give_up_ns: int) -> None:
        listener = self._open()
        for k in range(_ACCEPTS_PER_DRAIN):
            if k and time.perf_counter_ns() > give_up_ns:
                return
            try:
                sock, addr = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # out of descriptors, or the client reset before we took it
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    return
                continue
            now_ns = time.time_ns()
            if self._filter and not self._source_allowed(addr[0]):
                sock.close()
                self.drop("source_not_allowed")
                continue
            if len(self._conns) >= self.config.max_connections and not self._evict_unearned(now_ns):
                sock.close()
                self.drop("connection_limit")
                continue
            sock.setblocking(False)
            conn = _Connection(sock, (addr[0], addr[1]), now_ns, accepted_ns=now_ns)
            self._conns[sock.fileno()] = conn
            self._selector.register(sock, selectors.EVENT_READ, conn)

    def _evict_unearned(self, now_ns: int) -> bool:
        """Close the connection that has earned its slot least, if no valid sample came from it for
        ``IDLE_EVICT_S``: one that never sent one first, the oldest first; True if one was closed.

        Bytes alone earn nothing: a client trickling junk or blank lines holds no slot against a headset."""
        victim = min(self._conns.values(), key=lambda c: (c.last_valid_ns, c.accepted_ns))
        if victim.last_valid_ns and now_ns - victim.last_valid_ns < self._idle_evict_ns:
            return False
        self._close_connection(victim)
        self.drop("evicted")
        return True

    def _read(self, conn: _Connection, cap: int) -> int:
        """Read at most ``cap`` bytes of ``conn`` (fewer if that would hold over ``READ_CAP_BYTES``); the
        rest waits in the kernel, whose buffer filling up stops the sender. Returns the bytes read."""
        size = min(cap, READ_CAP_BYTES - len(conn.buf))
        if size <= 0 or conn.closed or conn.sock.fileno() < 0:
            # (a negative descriptor: evicted by an accept earlier in this drain, after select reported it)
            return 0  # still processing what we hold; the kernel buffer and TCP flow control wait
        try:
            data = conn.sock.recv(size)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            data = b""
        if not data:
            conn.closed = True
            self._selector.unregister(conn.sock)  # a closed socket stays readable: stop polling it
            return 0
        conn.t_read_ns = conn.last_active_ns = time.time_ns()
        conn.buf += data
        return len(data)

    def _process(self, conn: _Connection, latest: dict[str, HandFrame], raw: list[tuple[int, bytes]],
                 limit: int, give_up_ns: int) -> int:
        """Examine at most ``limit`` of the lines ``conn`` holds (a run of blank lines, an overlong line's
        tail and each sample line count one each), taking the samples; returns how many were examined."""
        buf = conn.buf
        work = 0
        while work < limit:
            if not conn.skipping:
                self._skip_blank(conn)
            end = buf.find(b"\n")
            if end < 0:
                if len(buf) > MAX_DATAGRAM_BYTES:  # no newline within a sample's worth of bytes
                    if not conn.skipping:
                        self._received += 1
                        self.drop("oversized")
                        conn.skipping = True
                        conn.in_blank_run = False
                    buf.clear()
                break
            work += 1
            line = bytes(buf[:end]).rstrip(b"\r")
            del buf[:end + 1]
            conn.in_blank_run = False
            if conn.skipping:  # the tail of an overlong line
                conn.skipping = False
            elif len(line) > MAX_DATAGRAM_BYTES:
                self._received += 1
                self.drop("oversized")
            elif line.strip():
                self._line(conn, line, latest, raw)
            if time.perf_counter_ns() > give_up_ns:
                break
        if conn.closed and buf.find(b"\n") < 0:
            buf.clear()  # an unterminated last line of a closed connection never completes
        return work

    def _skip_blank(self, conn: _Connection) -> None:
        """Drop the complete blank lines at the front of ``conn.buf`` in one step, counting each beyond the
        first of a run ``blank_line``: HTS's landmarks-only message starts with one empty line; more is junk."""
        buf = conn.buf
        first = _first_not_blank(buf)
        cut = buf.rfind(b"\n", 0, first)
        if cut < 0:
            return
        lines = buf.count(b"\n", 0, cut + 1)
        extra = lines - (0 if conn.in_blank_run else 1)
        if extra:
            self._received += extra
            self._dropped["blank_line"] += extra
        conn.in_blank_run = first == len(buf)
        del buf[:cut + 1]

    def _line(self, conn: _Connection, line: bytes, latest: dict[str, HandFrame],
              raw: list[tuple[int, bytes]]) -> int:
        """Pair one line into samples and take them; returns how many samples were taken."""
        t_ns = conn.t_read_ns
        label = _PAIR_LABEL.match(line)
        if label is None:  # vrimit JSON, a head pose, junk: one line is one sample
            self._take(conn, line, t_ns, latest, raw)
            return 1
        side, kind, frame_id = label.groups()
        waiting = conn.pending.pop(side, None)
        taken = 0
        if kind == b"wrist":
            if waiting is not None:  # the previous wrist line got no landmarks: a wrist-only sample
                self._take(conn, waiting[0], waiting[1], latest, raw)
                taken = 1
            conn.pending[side] = (line, t_ns, frame_id)
            return taken
        if waiting is not None and waiting[2] == frame_id:
            self._take(conn, waiting[0] + b"\n" + line, t_ns, latest, raw)
            return 1
        if waiting is not None:
            self._take(conn, waiting[0], waiting[1], latest, raw)
            taken = 1
        self._take(conn, line, t_ns, latest, raw)  # landmarks-only
        return taken + 1

    def _expire_pending(self, conn: _Connection, latest: dict[str, HandFrame], raw: list[tuple[int, bytes]]) -> None:
        now_ns = time.time_ns()
        for side, (line, t_ns, _frame_id) in list(conn.pending.items()):
            if now_ns - t_ns >= self._pair_wait_ns:
                del conn.pending[side]
                self._take(conn, line, t_ns, latest, raw)

    def _take(self, conn: _Connection, data: bytes, t_ns: int, latest: dict[str, HandFrame],
              raw: list[tuple[int, bytes]]) -> None:
        self._received += 1
        before = self._accepted
        self.take(data, t_ns, conn.peer, latest, raw)
        if self._accepted > before:
            conn.valid += 1
            conn.last_valid_ns = time.time_ns()

    def flush(self) -> int:
        """Discard every pending byte unread and return how many lines that was: after a deliberate
        pause the backlog is history, not input."""
        self._open()
        lines = 0
        for conn in list(self._conns.values()):
            lines += conn.buf.count(b"\n") + len(conn.pending)
            conn.buf.clear()
            conn.pending.clear()
            conn.skipping = False
            while not conn.closed:
                self._read(conn, READ_CAP_BYTES)
                if not conn.buf:
                    break
                lines += conn.buf.count(b"\n")
                conn.buf.clear()
        return lines

    def _close_connection(self, conn: _Connection) -> None:
        self._conns.pop(conn.sock.fileno(), None)
        if not conn.closed:
            self._selector.unregister(conn.sock)
        conn.sock.close()

    def close(self) -> None:
        """Close every connection and the listener; further ``drain()`` calls raise ``VrimitError``."""
        for conn in list(self._conns.values()):
            self._close_connection(conn)
        if self._listener is not None:
            self._selector.close()
            self._listener.close()
            self._listener = None

    def __enter__(self) -> TcpReceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _first_not_blank(buf: bytearray) -> int:
    """The index of the first byte of ``buf`` that is not white space (``len(buf)`` if none): a regular
    expression over the first ``_BLANK_SCAN`` bytes (a line normally starts there), a translation past them."""
    found = _NOT_BLANK.search(buf, 0, _BLANK_SCAN)
    if found is not None:
        return found.start()
    if len(buf) <= _BLANK_SCAN:
        return len(buf)
    k = buf.translate(_BLANK_TABLE).find(1, _BLANK_SCAN)
    return len(buf) if k < 0 else k
