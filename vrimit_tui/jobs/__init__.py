"""Long jobs (augment, train, eval) as processes of their own that outlive the app, found again from disk.

``board.JobBoard`` is what the operator app drives: it starts a ``specs`` job as the ``vrimit``
command line it stands for (``process``, ``child``), keeps each job's folder (``record``), and reads
where each job stands (``status``, ``progress``).
"""
