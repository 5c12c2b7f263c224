"""Benchmarks behind ``vrimit bench NAME``: each module has ``NAME``, ``HELP``, ``add_arguments``
and ``run(args) -> dict`` (printed as one JSON object). Timing lives here, never in tests.
"""
