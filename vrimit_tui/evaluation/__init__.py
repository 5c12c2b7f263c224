"""Closed-loop evaluation: policies, rollouts in PyBullet, parallel runs and success statistics."""
