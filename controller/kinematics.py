"""The kinematics of (8a), η̇ = J(ψ) ν_r + v_c, solved for the body-frame velocity.

One definition for every place that turns a velocity over ground into the velocity
relative to the water: the bridge's ground velocity source (:mod:`bridge.core.control`),
the in-process sensor loop (:mod:`sim.observed`) and the observer's start
(:mod:`controller.observer`). Pure float arithmetic, no I/O.
"""

from __future__ import annotations

import math


def relative_velocity_body(psi: float, v_north: float, v_east: float,
                           current: tuple[float, float]) -> tuple[float, float]:
    """(u_r, v_r) = the first two rows of Jᵀ(ψ) (v_ground − v_c), from (8a).

    Parameters
    ----------
    psi : heading [rad]
    v_north, v_east : velocity over ground, NED [m/s]
    current : (north, east) current [m/s] (an estimate, or zero)

    Returns
    -------
    (u_r, v_r): surge and sway relative to the water [m/s]. The operations are in a
    fixed order (cos, sin, the differences, then the rotation) so that every caller
    gets the same bits.
    """
    c, s = math.cos(psi), math.sin(psi)
    dn = v_north - current[0]
    de = v_east - current[1]
    return c * dn + s * de, -s * dn + c * de
