"""vrimit: VR hand-tracking teleoperation, demo recording and imitation learning."""

__version__ = "0.1.0"
