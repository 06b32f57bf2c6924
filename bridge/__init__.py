"""vesselguide's bridge: everything that talks to a vehicle, a ground station or a log.

The sub-packages, in the order they may import one another (``tests/test_layers.py``
checks it: a package imports only those before it, and ``sim`` and ``controller``):

``bridge.core``
    The receive → decide → send path, free of sockets and clocks: telemetry intake and
    the plausibility gate, the control step, link supervision (heartbeat, streams, the
    stale failsafe), the autopilot's supervision, the ``[bridge]`` settings.
``bridge.gcs``
    The bridge as a ground station sees it: parameters, commands, missions.
``bridge.daemon``
    The core on a live link: sockets, the tlog/state/checkpoint writer, the loop.
``bridge.replay``
    The core fed from a recorded tlog, and the ``--check`` verdict.
``bridge.sitl``
    Whole loops as child processes: the bundled plant, ArduPilot firmware, calibration.
``bridge.analysis``
    What a run leaves behind: reports and figures, campaigns and their tables.
``bridge.cli``
    The ``vesselguide`` command line: argument parsing over the ``run_*`` functions.
"""
