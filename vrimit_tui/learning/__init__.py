"""Learning from demos: BC and the stochastic IBC model, demo augmentation, training, Figure 4.

Import from the submodules (``models``, ``train``, ``policy``, ...); this package imports nothing
heavy, so the command line stays fast.
"""
