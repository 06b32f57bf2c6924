"""The bridge as a ground-station-visible component.

``bridge.gcs.frontend``
    :class:`GcsFrontEnd` wraps a :class:`bridge.core.bridge.BridgeCore` (``front.core``;
    nothing else forwarded): commands, missions, parameter changes applied between
    control steps; ``[gcs]`` → :class:`GcsSettings`.
``bridge.gcs.commands``
    The bridge's states and the command table (COMMAND_LONG/INT → result, transition).
``bridge.gcs.missions``
    Mission downloads and when they are due; a downloaded mission → the path to follow.
``bridge.gcs.params``
    The parameter protocol on the bridge's own component (``VG_*``), validated, saved.
"""
