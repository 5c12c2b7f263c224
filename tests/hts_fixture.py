"""The one real Hand Tracking Streamer datagram we have: the example of HTS's CONNECTIONS.md, a byte copy of
shared/fixtures/hts_right_hand.txt in tests/fixtures, so the tests run from a bare checkout."""

from pathlib import Path

HTS_DOC_DATAGRAM = (Path(__file__).resolve().parent / "fixtures" / "hts_right_hand.txt").read_bytes()
