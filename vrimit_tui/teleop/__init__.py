"""Retargeting: the smoothed hand → an end-effector target and a gripper opening."""
