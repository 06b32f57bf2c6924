"""Where the bridge takes ν_r and the position from ([bridge] velocity_source,
position_source)."""

from __future__ import annotations

from enum import StrEnum


class VelocitySource(StrEnum):
    WATER = "water"    # ν_r measured (DEBUG_VECT VEL_WATER): the paper's assumption
    GROUND = "ground"  # ν_r ≈ Jᵀ (v_ground − v̂_c), certainty equivalence
    OBSERVER = "observer"  # ν̂_r, v̂_c of an observer on GNSS + heading + τ (estimation.py)


class PositionSource(StrEnum):
    LOCAL = "local"    # LOCAL_POSITION_NED
    GLOBAL = "global"  # GLOBAL_POSITION_INT about an origin
