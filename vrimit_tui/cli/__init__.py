"""The ``vrimit`` command line: one module per command under ``commands/``."""
