"""Replay: the bridge's own decode-and-control path over a recorded tlog.

``bridge.replay.player``
    Every recorded message through the same :class:`bridge.core.bridge.BridgeCore`.
``bridge.replay.verdict``
    ``replay --check``: did it reproduce the recorded setpoints?
"""
