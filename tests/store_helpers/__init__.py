"""Helpers of the store tests: deterministic episodes and the subprocess the kill tests SIGKILL."""
