"""The operator's session: the engine, the hand source, the task's episodes and the store, behind one object."""

from vrimit_tui.session.config import SessionConfig, SyntheticConfig
from vrimit_tui.session.session import EngineLike, ReplayEngine, StoreSummary, TeleopSession

__all__ = ["EngineLike", "ReplayEngine", "SessionConfig", "StoreSummary", "SyntheticConfig", "TeleopSession"]
