"""The bridge as a ground-station-visible component.

``bridge.gcs.frontend``
    :class:`GcsFrontEnd` wraps a :class:`bridge.core.bridge.BridgeCore`: commands, missions,
    parameter changes applied between control steps.
``bridge.gcs.params``
    The parameter protocol on the bridge's own component (``VG_*``), validated, saved.
"""
