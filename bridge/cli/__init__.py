"""The ``vesselguide`` command line (``python -m bridge.cli`` runs it too).

``bridge.cli.main``
    ``main()``/``entry_point()``: the top-level parser and the dispatch; exit status 0,
    1 (a run failed), 2 (bad usage or configuration, one line).
``bridge.cli.options``
    The options several commands share (parser pieces, argument types, ``--path-from``
    and ``--encoder``/``--*-source`` applied to the config).
``bridge.cli.run_cmds``
    ``sim``, ``bridge``, ``plant``, ``sitl``: their parsers and handlers.
``bridge.cli.replay_cmds``
    ``replay`` (and ``--check``'s verdict).
``bridge.cli.report_cmds``
    ``report``, and the ``--report DIR`` of the run commands.
``bridge.cli.study_cmds``
    ``bench``, ``campaign``, ``calibrate``.
``bridge.cli.runs``
    Config loading with ``--controller``, and the in-process ``sim`` run (no parser).
"""
