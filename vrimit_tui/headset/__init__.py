"""The operator's view inside the headset: the scene mirrored from telemetry, rendered, streamed to HTS."""
