"""The ``vesselguide`` command line (``python -m bridge.cli`` runs it too).

``bridge.cli.main``
    The parser and the dispatch to keyword-only ``run_*`` functions; exit status 0, 1
    (a run failed), 2 (bad usage or configuration, one line).
``bridge.cli.runs``
    Config loading with ``--controller``, and the in-process ``sim`` command.
"""
