"""Argument types shared by the commands, each failing with a message argparse prints (exit 2)."""

from __future__ import annotations

import argparse
import ipaddress
from typing import NamedTuple

DEFAULT_LISTEN = ("127.0.0.1", 9000)
TRANSPORTS = ("udp", "tcp")


class Endpoint(NamedTuple):
    """Where to listen or send: transport, host, port (``tcp://127.0.0.1:8000``; plain ``HOST:PORT`` is UDP)."""

    transport: str
    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.transport}://{host}:{self.port}"


def host_port(text: str) -> tuple[str, int]:
    """Parse ``HOST:PORT`` (``[v6]:PORT`` for IPv6) into a tuple; argparse type."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {port_text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 0..65535, got {port}")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise argparse.ArgumentTypeError(f"host must be an IP address or localhost, got {host!r}") from None
    return host, port


def endpoint(text: str) -> Endpoint:
    """Parse ``[udp://|tcp://]HOST:PORT`` (no scheme means UDP); argparse type."""
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "udp", text
    if scheme not in TRANSPORTS:
        raise argparse.ArgumentTypeError(f"transport must be udp:// or tcp://, got {scheme}://")
    return Endpoint(scheme, *host_port(rest))


def _bounded(kind: type, lo: float | None, hi: float | None, what: str):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
        if value != value or (lo is not None and value < lo) or (hi is not None and value > hi):
            span = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
            raise argparse.ArgumentTypeError(f"{what} must be in {span}, got {text}")
        return value

    parse.__name__ = what
    return parse


def float_in(lo: float | None, hi: float | None, what: str = "value"):
    """argparse type: a float in [lo, hi] (None = unbounded), NaN refused."""
    return _bounded(float, lo, hi, what)


def int_in(lo: int | None, hi: int | None, what: str = "value"):
    """argparse type: an int in [lo, hi] (None = unbounded)."""
    return _bounded(int, lo, hi, what)


def int_list_in(lo: int | None, hi: int | None, what: str = "values"):
    """argparse type: one or more comma-separated ints, each in [lo, hi] (None = unbounded), e.g. ``10,25,50``."""
    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be integers separated by commas, got {text!r}") from None
        if any((lo is not None and v < lo) or (hi is not None and v > hi) for v in values):
            span = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
            raise argparse.ArgumentTypeError(f"{what} must each be in {span}, got {text!r}")
        return values

    parse.__name__ = what
    return parse


def add_listen_argument(parser: argparse.ArgumentParser) -> None:
    """``--listen [tcp://]HOST:PORT`` (an ``Endpoint``) with the contract's default, UDP 127.0.0.1:9000."""
    parser.add_argument(
        "--listen", type=endpoint, default=Endpoint("udp", *DEFAULT_LISTEN), metavar="[tcp://]HOST:PORT",
        help="address to receive hand samples on: UDP by default (127.0.0.1:9000), or tcp://HOST:PORT "
             "for Hand Tracking Streamer's TCP mode (its default target is 127.0.0.1:8000 through adb reverse)",
    )
