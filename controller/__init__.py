"""vesselguide's controllers: pure maths (no clock, no I/O), SI units in and out.

``controller.model``
    The vessel model (6)-(8b): mass matrix, Coriolis term, damping terms, the axes it
    is actuated in, and the one regressor table (floats or numpy arrays alike).
``controller.paths``
    Desired paths η_d(γ) and speed assignments v_d(γ) (Sec. 3).
``controller.adaptive``
    The paper's adaptive law: control (15), path parameter (21), adaptation (24a, 24b),
    anti-windup and projection; V3 (17) and V4 (22).
``controller.adaptive_batch``, ``controller.paths_batch``
    The same law and paths on arrays, N at once, beside the scalar ones (campaigns).
``controller.underactuated``
    The adaptive law for a vessel without sway force (τ_v = 0): guidance with the
    current estimate, command filter, adaptive surge/yaw inner loop (docs/underactuated.md).
``controller.baselines``, ``controller.los``
    The PID and line-of-sight baselines (LOS also in its underactuated form).
``controller.observer``
    An observer of ν_r and the current from GNSS and heading.
``controller.recovery``, ``controller.spline``, ``controller.legs``
    Reseating after divergence; a mission's path: its straight legs joined by C² turns
    (``legs``, the default) or a smooth spline through the waypoints (``spline``).
``controller.interface``, ``controller.registry``
    The one :class:`~controller.interface.Controller` protocol, and the controllers by
    name (``adaptive``, ``oracle``, ``fixed``, ``pid``, ``los``, ``under``), each saying
    whether it has a vectorised form and which axes it needs.
"""
