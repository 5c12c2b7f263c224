"""The teleop engine: a fixed-rate loop receive → smooth → retarget → ik → sim → record."""
