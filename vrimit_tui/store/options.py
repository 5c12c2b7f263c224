"""How a demo store is written: durability, chunk sizes, copy batch size, quality settings."""

from __future__ import annotations

from dataclasses import dataclass, field

from vrimit_tui.errors import ConfigError
from vrimit_tui.store.layout import Space
from vrimit_tui.store.quality import QualityConfig


@dataclass(frozen=True, slots=True)
class StoreOptions:
    """How a store is written. Chunk sizes apply when arrays are created (they live in ``.zarray``)."""

    durable: bool = True
    """fsync rows, commit and directories before a save returns (survives power loss, not only a kill)."""
    data_chunk_rows: int = 1024
    """Rows per chunk of ``data/*`` (~13 demos of 78 pairs)."""
    traj_chunk_rows: int = 16384
    """Rows per chunk of ``traj/*`` (16 s of control ticks at 1 kHz)."""
    raw_chunk_packets: int = 16384
    """Datagrams per chunk of ``raw/packet_ends`` and ``raw/t_recv_ns``."""
    raw_chunk_bytes: int = 1 << 18
    """Bytes per chunk of ``raw/bytes`` (256 KiB: a save re-encodes at most one partial chunk)."""
    ends_chunk: int = 4096
    """Episodes per chunk of the ``episode_ends`` arrays."""
    copy_batch_bytes: int = 32 << 20
    """Most bytes compact/export hold in memory at once, so memory stays flat on big stores."""
    quality: QualityConfig = field(default_factory=QualityConfig)

    def __post_init__(self) -> None:
        for name in ("data_chunk_rows", "traj_chunk_rows", "raw_chunk_packets", "raw_chunk_bytes", "ends_chunk"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 16 <= value <= 1 << 26:
                raise ConfigError(f"store {name} must be an integer in [16, 2^26], got {value!r}")
        if not isinstance(self.copy_batch_bytes, int) or self.copy_batch_bytes < 1 << 16:
            raise ConfigError(f"store copy_batch_bytes must be an integer >= 65536, got {self.copy_batch_bytes!r}")

    def chunk_rows(self, space: Space) -> int:
        return {"data": self.data_chunk_rows, "traj": self.traj_chunk_rows,
                "raw_packets": self.raw_chunk_packets, "raw_bytes": self.raw_chunk_bytes}[space]
