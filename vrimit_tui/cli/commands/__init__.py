"""Each module here is one ``vrimit`` command: ``NAME``, ``HELP``, ``add_arguments``, ``run``.

Modules are discovered, so adding a command touches no shared file. They import heavy
dependencies (pybullet, torch, zarr) inside ``run`` so that ``vrimit --help`` stays instant.
"""
