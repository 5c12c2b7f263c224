"""Helpers of the store and learning tests: deterministic episodes, a ToyReach demo store, and the subprocess
the kill tests SIGKILL."""
