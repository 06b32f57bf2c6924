"""The bridge's decision logic, free of sockets and clocks: messages in, messages out.

The receive → decide → send path, in the order a message takes it:

``bridge.core.bridge``
    :class:`BridgeCore`: ``handle(msg, now)`` and ``tick(now)`` return the messages to
    send; message intake (the wanted ids, :class:`TelemetryAssembler` → a
    :class:`TelemetryState`). The core owns a control part and a supervision part.
``bridge.core.state``
    :class:`CoreState`, the one object the core's parts share (settings in force, the
    controller and its state, the observer, the counters, the stale/hold flags).
``bridge.core.gate``
    Plausibility of each sample against the last accepted one of its stream.
``bridge.core.sources``
    Where ν_r and the position come from (``[bridge] velocity_source``, ``position_source``).
``bridge.core.control``
    :class:`ControlStep`: measurement → controller → saturation → setpoint, recoveries.
``bridge.core.supervision``
    :class:`LinkSupervision`: heartbeat, stream requests, keep-alive, the stale failsafe
    (``enter_stale``, which replay calls too), the status line.
``bridge.core.rates``
    Streams as received (:class:`RateWindow`, the one rate watcher): re-assert a rate
    another ground station lowered; the vehicle supervisor's fallback uses it too.
``bridge.core.autopilot``
    The vehicle as a companion computer sees it: identity, arming, whether we may command.
``bridge.core.settings``
    The ``[bridge]`` section of a scenario file → :class:`BridgeSettings`.
"""
