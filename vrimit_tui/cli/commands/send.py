"""``vrimit send``: stream a synthetic hand to a UDP (or TCP) receiver, with tracker noise and network faults."""

from __future__ import annotations

import argparse
import json
import math
import sys

from vrimit_tui.cli.args import DEFAULT_LISTEN, Endpoint, endpoint, float_in, int_in
from vrimit_tui.cli.engine_options import add_key_options
from vrimit_tui.hand.protocol import FORMAT_NAMES
from vrimit_tui.hand.synthetic import PATH_NAMES

NAME = "send"
HELP = "stream a synthetic hand over UDP or TCP (vrimit json/binary or Hand Tracking Streamer text)"



def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--to", type=endpoint, default=Endpoint("udp", *DEFAULT_LISTEN), metavar="[tcp://]HOST:PORT",
        help="receiver address (default UDP 127.0.0.1:9000; tcp://HOST:PORT streams lines over TCP)",
    )
    parser.add_argument("--format", choices=FORMAT_NAMES, default="json",
                        help="wire format (default json); hts sends a hand at most every 10 ms, as the app does")
    parser.add_argument("--hts-debug", action="store_true",
                        help="hts: the app's debug labels, with frame counter and send time")
    parser.add_argument("--rate", type=float_in(30, 120, "rate"), default=90.0,
                        help="samples/s in [30, 120] (default 90)")
    parser.add_argument("--hand", choices=("right", "left"), default="right", help="which hand it is (right)")
    parser.add_argument("--layout", choices=("openxr26", "mediapipe21"), default="openxr26",
                        help="joint layout of json/binary datagrams (hts always sends 21 landmarks)")
    parser.add_argument("--path", choices=PATH_NAMES, default="circle", help="wrist motion (default circle)")
    parser.add_argument("--duration", type=float_in(0, None, "duration"), default=None, metavar="S",
                        help="seconds to stream (default: the path's length; line/circle/still run until Ctrl-C)")
    parser.add_argument("--noise-mm", type=float_in(0, 100, "noise"), default=0.0, help="white noise std per axis [mm]")
    parser.add_argument("--tremor-mm", type=float_in(0, 100, "tremor"), default=0.0, help="tremor amplitude [mm]")
    parser.add_argument("--tremor-hz", type=float_in(0, 50, "tremor frequency"), default=9.0,
                        help="tremor frequency [Hz] (default 9)")
    parser.add_argument("--outlier-prob", type=float_in(0, 1, "outlier probability"), default=0.0,
                        help="probability per sample of a 5 cm outlier jump")
    parser.add_argument("--dropout-prob", type=float_in(0, 1, "dropout probability"), default=0.0,
                        help="probability per sample that a dropout starts")
    parser.add_argument("--dropout-ms", type=float_in(0, 10_000, "dropout length"), default=100.0,
                        help="length of each dropout [ms] (default 100)")
    parser.add_argument("--latency-ms", type=float_in(0, 5_000, "latency"), default=0.0, help="added latency [ms]")
    parser.add_argument("--jitter-ms", type=float_in(0, 1_000, "jitter"), default=0.0,
                        help="std of extra random latency [ms]; large values reorder datagrams")
    add_key_options(parser, "file holding the shared HMAC key (binary format only; or set VRIMIT_KEY_FILE, "
                            "or VRIMIT_KEY to the key itself); signed samples carry this machine's wall-clock time")
    parser.add_argument("--seed", type=int_in(0, 2**32 - 1, "seed"), default=0, help="random seed (default 0)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    from vrimit_tui.errors import ConfigError
    from vrimit_tui.hand.noise import NoiseConfig
    from vrimit_tui.hand.protocol import load_key
    from vrimit_tui.hand.sender import HandSender, SenderConfig
    from vrimit_tui.hand.synthetic import make_path

    loaded = load_key(args.key_file)
    key = loaded[0] if loaded is not None else None
    if loaded is not None and args.format != "binary":
        raise ConfigError(f"a key is configured ({loaded[1]}) and only the binary format can be signed: "
                          f"send --format binary, or drop the key")
    path = make_path(args.path, hand=args.hand)
    duration_s = args.duration
    if duration_s is None and math.isfinite(path.duration_s):
        duration_s = path.duration_s
    noise = NoiseConfig(
        white_std_m=args.noise_mm * 1e-3, tremor_amp_m=args.tremor_mm * 1e-3, tremor_hz=args.tremor_hz,
        outlier_prob=args.outlier_prob,
    )
    config = SenderConfig(
        target=(args.to.host, args.to.port), transport=args.to.transport, fmt=args.format, hts_debug=args.hts_debug,
        rate_hz=args.rate, hand=args.hand, layout=args.layout, path=args.path,
        noise=noise, dropout_prob=args.dropout_prob, dropout_burst_s=args.dropout_ms * 1e-3,
        latency_ms=args.latency_ms, latency_jitter_ms=args.jitter_ms, key=key, duration_s=duration_s,
        seed=args.seed,
    )
    sender = HandSender(config, path)
    if not args.json:
        until = f"for {duration_s:.1f} s" if duration_s is not None else "until Ctrl-C"
        print(f"vrimit send: {args.format} {args.hand} hand, path {args.path}, {args.rate:g} Hz to {args.to} "
              f"{until}", file=sys.stderr)
    interrupted = False
    try:
        _stream(sender, str(args.to))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        sender.close()
    # Over the intervals between sends: n datagrams at f Hz span (n - 1) / f seconds.
    rate_hz = (sender.sent - 1) / sender.elapsed_s if sender.sent > 1 and sender.elapsed_s > 0 else 0.0
    summary = {
        "target": str(args.to), "format": args.format, "hand": args.hand, "path": args.path,
        "samples": sender.samples, "sent": sender.sent, "dropped_by_dropout": sender.dropped,
        "send_errors": sender.send_errors, "refused": sender.refused, "connects": sender.connects,
        "last_send_error": sender.last_send_error,
        "elapsed_s": round(sender.elapsed_s, 3), "rate_hz": round(rate_hz, 2),
        "interrupted": interrupted,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        other = sender.send_errors - sender.refused
        errors = f", {sender.refused} refused (nothing listens there)" if sender.refused else ""
        errors += f", {other} send errors ({sender.last_send_error})" if other else ""
        print(f"sent {sender.sent} of {sender.samples} samples ({args.format}) to {args.to} in "
              f"{sender.elapsed_s:.1f} s ({summary['rate_hz']:g}/s), {sender.dropped} dropped by dropout{errors}")
    if sender.sent == 0 and sender.send_errors:
        print(f"vrimit: error: nothing could be sent to {args.to}: {sender.last_send_error}", file=sys.stderr)
        return 1
    return 0


def _stream(sender, target: str) -> None:
    """Run ``sender`` to its end, saying once on stderr when sends start failing (it keeps sending)."""
    sender.start()
    warned = False
    while sender.running:
        sender.join(0.1)
        if sender.send_errors and not warned:
            warned = True
            why = ("nothing listens there (connection refused)" if sender.refused
                   else f"sending fails: {sender.last_send_error}")
            print(f"vrimit send: {target}: {why}; still sending", file=sys.stderr, flush=True)
    sender.join()
