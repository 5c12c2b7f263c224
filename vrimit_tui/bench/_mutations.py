"""Bad hand datagrams for the reliability benches: mutations of valid packets of every wire format, and noise.

``Fuzzer`` draws, from a seed, datagrams that are each labelled with the format they were made from
(``json``, ``binary``, ``hts`` or ``random``) and how (``MUTATIONS`` or ``RANDOM_KINDS``). It is
reproducible for a seed and cheap enough to feed thousands of datagrams a second from one process.
``predict`` says what the decoder makes of a datagram on its own (the receiver adds checks that
depend on its state: stale sequence numbers, landmarks placed at a remembered wrist pose).
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Final

import numpy as np

from vrimit_tui.hand.protocol import (
    BINARY_MAGIC,
    CODECS,
    FORMAT_NAMES,
    DecodeError,
    HtsWristMemory,
    decode,
)
from vrimit_tui.hand.synthetic import DEFAULT_CENTER_M, SyntheticHand
from vrimit_tui.types import Hand

FORMATS: Final = (*FORMAT_NAMES, "random")
MUTATIONS: Final = ("flip_bytes", "truncate", "insert_bytes", "splice", "bad_token", "random_tail", "oversize",
                    "huge_coordinate", "nan_coordinate", "bad_field")
"""How a valid packet is damaged (each is named in the bench's counts)."""
RANDOM_KINDS: Final = ("random_bytes", "random_text", "empty")
"""Datagrams made of nothing valid at all."""
SIGNING_KEY: Final = b"vrimit-fuzz-key-0123456789abcdef"
"""Key of the signed binary seeds (the engine under test has none, so they arrive as signed but unchecked)."""
_TOKENS: Final = (b"NaN", b"Infinity", b"-1e999", b"1e400", b"true", b"null", b"[]", b"{}", b'"x"', b"1" * 400,
                  b"\xff\xfe", b",", b"]", b"}", b"\n", b"| f = 9 | t = 9:", b"nan", b"inf", b"0,5", b"Head ")
_JSON_FIELDS: Final = (b'"v":1', b'"seq":', b'"hand":"right"', b'"hand":"left"', b'"layout":"openxr26"',
                       b'"layout":"mediapipe21"', b'"joints":', b'"pinch":')
_JSON_SWAPS: Final = (b'"v":2', b'"seq":-1', b'"hand":"middle"', b'"layout":"hands3"', b'"joints":[[1,2]],',
                      b'"pinch":"x"', b'"seq":1.5', b'"t":null')


@dataclass(frozen=True, slots=True)
class FuzzDatagram:
    """One datagram to send and what it was made from."""

    fmt: str
    """The wire format it was made from, or ``random``."""
    kind: str
    """The mutation (``MUTATIONS``) or random kind (``RANDOM_KINDS``)."""
    payload: bytes


def valid_seeds(rng: random.Random, t_s: float, seq: int) -> list[tuple[str, bytes]]:
    """Valid packets of every format of the codec table, both hands and both layouts, some with untracked joints and
    some signed, posed near where an operator's hand rests: what the mutations start from."""
    out: list[tuple[str, bytes]] = []
    for hand in ("right", "left"):
        for layout in ("openxr26", "mediapipe21"):
            synth = SyntheticHand(hand, layout)
            pos = np.asarray(DEFAULT_CENTER_M[hand]) + np.array([rng.uniform(-0.1, 0.1) for _ in range(3)])
            frame = synth.frame(pos, [0.0, 0.0, 0.0, 1.0], rng.random(), seq=seq, t_sample_s=t_s)
            if rng.random() < 0.5:
                frame.valid[rng.randrange(len(frame.valid))] = False
            for codec in CODECS:  # some signed, some HTS with its debug labels
                key = SIGNING_KEY if codec.signable and rng.random() < 0.3 else None
                out.append((codec.name, codec.encode(frame, key, codec.name == "hts" and rng.random() < 0.3)))
    return out


def mutate(data: bytes, kind: str, rng: random.Random, others: list[bytes]) -> bytes:
    """``data`` damaged the way ``kind`` (one of ``MUTATIONS``) says; ``others`` feed splices."""
    d = bytearray(data)
    if kind == "flip_bytes" and d:
        for _ in range(rng.randint(1, 8)):
            d[rng.randrange(len(d))] = rng.randrange(256)
    elif kind == "truncate":
        d = d[: rng.randrange(len(d) + 1)]
    elif kind == "insert_bytes":
        pos = rng.randrange(len(d) + 1)
        d[pos:pos] = rng.randbytes(rng.randint(1, 16))
    elif kind == "splice":
        other = rng.choice(others)
        a = rng.randrange(len(other))
        d[rng.randrange(len(d) + 1):] = other[a: a + rng.randint(1, 64)]
    elif kind == "bad_token":
        pos = rng.randrange(len(d) + 1)
        d[pos: pos + rng.randint(0, 6)] = rng.choice(_TOKENS)
    elif kind == "random_tail":
        d = d[: rng.randint(0, 8)] + bytearray(rng.randbytes(rng.randint(0, 300)))
    elif kind == "oversize":
        d = d + bytearray(b" " * rng.randint(4097, 6000))
    elif kind in ("huge_coordinate", "nan_coordinate"):
        d = _bad_coordinate(d, kind == "nan_coordinate", rng)
    elif kind == "bad_field":
        d = _bad_field(d, rng)
    return bytes(d)


def _bad_coordinate(d: bytearray, nan: bool, rng: random.Random) -> bytearray:
    """One joint coordinate made NaN/inf or metres away, in the datagram's own encoding."""
    if d[:4] == BINARY_MAGIC and len(d) >= 32:
        n_joints = d[7]
        offset = 20 + 4 * rng.randrange(max(1, 3 * n_joints))
        value = rng.choice((float("nan"), float("inf"), -float("inf"))) if nan else rng.choice((3.5, -40.0, 1e30))
        d[offset: offset + 4] = np.array([value], dtype="<f4").tobytes()
        return d
    token = rng.choice((b"NaN", b"nan", b"Infinity")) if nan else rng.choice((b"12.5", b"-3.0001", b"1e30"))
    starts = [i + 1 for i, c in enumerate(d) if c in b"[, " and i + 1 < len(d) and d[i + 1] in b"-0123456789"]
    if not starts:
        return d + token
    a = rng.choice(starts)
    b = a
    while b < len(d) and d[b] in b"-+.0123456789e":
        b += 1
    d[a:b] = token
    return d


def _bad_field(d: bytearray, rng: random.Random) -> bytearray:
    """A header field changed to a value of the right shape but the wrong meaning."""
    if d[:4] == BINARY_MAGIC and len(d) >= 20:
        field = rng.choice((3, 4, 5, 6, 7))  # version byte, layout, hand, flags, n_joints
        d[field] = rng.choice((0, 2, 3, 4, 7, 21, 26, 255))
        return d
    text = bytes(d)
    for old in rng.sample(_JSON_FIELDS, len(_JSON_FIELDS)):
        if old in text:
            return bytearray(text.replace(old, rng.choice(_JSON_SWAPS), 1))
    for old, new in ((b"Right", b"Middle"), (b"Left", b"Lfet"), (b"landmarks", b"landmark"), (b"wrist", b"wrists")):
        if old in text:
            return bytearray(text.replace(old, new, 1))
    return d


def random_datagram(kind: str, rng: random.Random) -> bytes:
    """A datagram of ``kind`` (one of ``RANDOM_KINDS``): noise, printable noise, or nothing."""
    if kind == "empty":
        return b""
    n = rng.choice((rng.randint(1, 64), rng.randint(1, 1500), rng.randint(1, 6000)))
    if kind == "random_text":
        return bytes(rng.choice(b"{}[]\":,.-0123456789eE abcdefghijklmnopqrstuvwxyzRL\n") for _ in range(n))
    return rng.randbytes(n)


class Fuzzer:
    """Draws bad datagrams from a seed: a quarter random, the rest mutations spread over the three formats."""

    def __init__(self, seed: int) -> None:
        self._rng = random.Random(seed)
        self._seeds: list[tuple[str, bytes]] = []
        self._by_fmt: dict[str, list[bytes]] = {}
        self._drawn = 0

    def _refresh(self, t_s: float) -> None:
        self._seeds = valid_seeds(self._rng, t_s, self._rng.randrange(1 << 31))
        self._by_fmt = {f: [p for g, p in self._seeds if g == f] for f in FORMAT_NAMES}

    def draw(self, t_s: float) -> FuzzDatagram:
        """The next datagram; valid seeds are renewed every 64 draws, carrying sample time ``t_s``."""
        rng = self._rng
        if self._drawn % 64 == 0:
            self._refresh(t_s)
        self._drawn += 1
        fmt = rng.choice(FORMATS)
        if fmt == "random":
            kind = rng.choice(RANDOM_KINDS)
            return FuzzDatagram(fmt, kind, random_datagram(kind, rng))
        kind = rng.choice(MUTATIONS)
        data = rng.choice(self._by_fmt[fmt])
        return FuzzDatagram(fmt, kind, mutate(data, kind, rng, [p for _, p in self._seeds]))


def _permissive_wrists() -> HtsWristMemory:
    """A wrist memory that holds a fresh pose of both hands at time 0: landmarks-only samples then
    decode as the engine would decode them right after a valid HTS sample of that hand."""
    memory = HtsWristMemory(max_age_s=1e9)
    for hand in ("right", "left"):
        synth = SyntheticHand(hand, "mediapipe21")
        memory.remember(synth.frame(DEFAULT_CENTER_M[hand], [0.0, 0.0, 0.0, 1.0], 0.0, seq=0, t_sample_s=0.0))
    return memory


class Predictor:
    """What the decoder alone makes of a datagram: ``("accepted", hand)`` or ``("dropped", reason)``."""

    def __init__(self) -> None:
        self._wrists = _permissive_wrists()

    def __call__(self, payload: bytes) -> tuple[str, str]:
        try:
            frame = decode(payload, 0, None, self._wrists)
        except DecodeError as exc:
            return "dropped", exc.reason
        hand: Hand = frame.hand
        return "accepted", hand
