"""The teleop screen's panels, one module per concern; each takes a telemetry snapshot through ``show``."""
