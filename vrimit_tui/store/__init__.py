"""Demo recording and the zarr demo store.

``recorder`` (pure numpy, imported by the engine) samples state-action pairs from the live loop;
``store`` keeps episodes in a zarr format 2 directory in the Diffusion Policy ReplayBuffer layout,
crash-safe (see docs/store.md), on top of ``commit``, ``arrays``, ``compaction``, ``options`` and
``fsio``. Import from the submodules; this package imports nothing heavy.
"""
