"""The bridge's decision logic, free of sockets and clocks: messages in, messages out.

The receive → decide → send path, in the order a message takes it:

``bridge.core.bridge``
    :class:`BridgeCore`: ``handle(msg, now)`` and ``tick(now)`` return the messages to
    send; message intake (the wanted ids, :class:`TelemetryAssembler`).
``bridge.core.gate``
    Plausibility of each sample against the last accepted one of its stream.
``bridge.core.sources``
    Where ν_r and the position come from (``[bridge] velocity_source``, ``position_source``).
``bridge.core.control``
    The control step: measurement → controller → saturation → setpoint.
``bridge.core.supervision``
    Heartbeat, stream requests, keep-alive, the stale failsafe, the status line.
``bridge.core.rates``
    Streams as received: re-assert a rate another ground station lowered.
``bridge.core.autopilot``
    The vehicle as a companion computer sees it: identity, arming, whether we may command.
``bridge.core.settings``
    The ``[bridge]`` section of a scenario file → :class:`BridgeSettings`.
"""
