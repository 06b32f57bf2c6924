"""Vessel model of the paper: mass matrix, Coriolis term and linear-in-parameters damping.

Equation numbers refer to Almeida, Silvestre & Pascoal (IFAC 2007) as corrected in
``docs/controller-math.md``::

    M ν̇_r = τ − C(ν_r) ν_r + Φ(ν_r) φ                                   (6)
          = τ − C(ν_r) ν_r + Φ_k(ν_r) φ_k + Φ_u(ν_r) φ_u                  (7), (8b)

Damping is a list of named terms in SNAME notation, ``<row>_<regressor>``: the row
letter says which equation the term acts in (``X`` surge, ``Y`` sway, ``N`` yaw), the
regressor is one of :data:`REGRESSORS`. So ``Y_|r|v`` is the coefficient of
``|r| v_r`` in the sway equation. Every column of Φ therefore has exactly one
non-zero entry, which the hot loop exploits: Φ_u φ̂ and π = Φ_uᵀ z2 cost one
multiplication per term.

All arithmetic here is scalar float algebra: three degrees of freedom do not pay
for numpy's per-call overhead. :func:`regressor_table` uses only ``abs`` and ``*``, so
the same function gives the table on numpy arrays, element by element: the vectorised
law (:mod:`controller.adaptive_batch`) and plant (:mod:`sim.batch`) call it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from functools import cached_property

import numpy as np

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


class CoriolisModel(StrEnum):
    """Which C(ν_r) the plant has and the controller cancels."""

    PAPER = "paper"  # Sec. 5: C ν_r = (−m_v r v_r, m_u r u_r, 0)
    FOSSEN = "fossen"  # full 3-DOF rigid body + added mass: third row (m_v − m_u) u_r v_r


#: Regressors available for damping terms, in the order :func:`regressor_table` gives
#: them. ``v*v`` is the literal OCR'd form ``v_r v_r`` of Table 1, kept for comparison
#: only: it is not dissipative (it pushes the hull to one side whatever the sign of v_r).
REGRESSORS = ("u", "|u|u", "v", "|v|v", "|r|v", "r", "|r|r", "v*v")

ROWS = {"X": 0, "Y": 1, "N": 2}
#: The three axes a vessel may be actuated in, in τ's order ([vessel] actuated).
AXES = ("surge", "sway", "yaw")
#: index of each regressor in :func:`regressor_table`
REGRESSOR_INDEX = {name: i for i, name in enumerate(REGRESSORS)}
#: each regressor of :func:`regressor_table` as a Python expression of u, v, r with the
#: same operations (for the compiled law, controller/adaptive_law.py, which computes only
#: those it uses; tests/test_adaptive_law.py checks the two agree bit for bit)
REGRESSOR_SOURCE = ("u", "abs(u) * u", "v", "abs(v) * v", "abs(r) * v", "r", "abs(r) * r",
                    "v * v")


def regressor_table(u: float, v: float, r: float) -> tuple[float, ...]:
    """Every regressor of :data:`REGRESSORS` at (u_r [m/s], v_r [m/s], r [rad/s]), in
    that order: the one definition of the regressors, for the plant and the controller,
    scalar and vectorised (floats or numpy arrays of one shape, elementwise).

    Computed once per evaluation and indexed, which is cheaper than calling one
    function per damping term.
    """
    au, av, ar = abs(u), abs(v), abs(r)
    return (u, au * u, v, av * v, ar * v, r, ar * r, v * v)


def parse_term_name(name: str) -> tuple[int, str]:
    """Split an SNAME term name such as ``"N_|r|r"`` into (row index, regressor).

    Raises ValueError with a message listing what is accepted.
    """
    row, sep, regressor = name.partition("_")
    if not sep or row not in ROWS or regressor not in REGRESSORS:
        raise ValueError(
            f"unknown damping term {name!r}: expected <row>_<regressor> with row one of "
            f"{'/'.join(ROWS)} and regressor one of {', '.join(REGRESSORS)}"
        )
    return ROWS[row], regressor


@dataclass(frozen=True)
class DampingTerm:
    """One column of Φ(ν_r) with its coefficient, e.g. ``X_|u|u = −0.5 kg/m``."""

    name: str
    coefficient: float
    known: bool

    def __post_init__(self) -> None:
        parse_term_name(self.name)
        if not math.isfinite(self.coefficient):
            raise ValueError(f"damping term {self.name}: coefficient must be finite")

    @property
    def row(self) -> int:
        return parse_term_name(self.name)[0]

    @property
    def index(self) -> int:
        """Position of this term's regressor in :func:`regressor_table`."""
        return REGRESSOR_INDEX[parse_term_name(self.name)[1]]


@dataclass(frozen=True)
class VesselModel:
    """Mass matrix M (added mass included), Coriolis model and damping terms.

    ``mass_matrix`` is 3×3, symmetric positive definite (diagonal in the paper).
    ``tau_max`` holds the actuators' limits (X_max [N], Y_max [N], N_max [N·m]); it is
    not used by the control law (15) itself, only by whoever saturates its output.
    ``actuated`` names the axes of :data:`AXES` the vessel has force on (default all
    three; an underactuated surface vessel: ``("surge", "yaw")``): the plant applies no
    force on another axis, and a law that needs one refuses the vessel
    (:func:`controller.registry.refusal`).
    """

    mass_matrix: Mat3
    damping: tuple[DampingTerm, ...]
    coriolis: CoriolisModel = CoriolisModel.PAPER
    tau_max: Vec3 = (math.inf, math.inf, math.inf)
    actuated: tuple[str, ...] = AXES

    def __post_init__(self) -> None:
        M = np.asarray(self.mass_matrix, dtype=float)
        if M.shape != (3, 3) or not np.all(np.isfinite(M)):
            raise ValueError("mass matrix must be a finite 3x3 matrix")
        if not np.allclose(M, M.T, rtol=1e-12, atol=0.0):
            raise ValueError("mass matrix must be symmetric")
        if np.linalg.eigvalsh(M).min() <= 0.0:
            raise ValueError("mass matrix must be positive definite")
        names = [t.name for t in self.damping]
        if len(set(names)) != len(names):
            raise ValueError("damping terms must have distinct names")
        if any(not (t > 0.0) for t in self.tau_max):
            raise ValueError("tau_max entries must be positive")
        # Freeze nested sequences into tuples so the model is hashable and immutable.
        object.__setattr__(self, "mass_matrix", tuple(tuple(float(x) for x in row) for row in M))
        object.__setattr__(self, "damping", tuple(self.damping))
        object.__setattr__(self, "coriolis", CoriolisModel(self.coriolis))
        object.__setattr__(self, "tau_max", tuple(float(x) for x in self.tau_max))
        act = tuple(self.actuated)
        if any(a not in AXES for a in act) or len(set(act)) != len(act):
            raise ValueError(f"actuated axes must be distinct names of {', '.join(AXES)}, "
                             f"got {list(act)}")
        object.__setattr__(self, "actuated", tuple(a for a in AXES if a in act))

    @property
    def fully_actuated(self) -> bool:
        """Force on surge, sway and yaw (the paper's vessel)."""
        return len(self.actuated) == 3

    @cached_property
    def actuation_mask(self) -> Vec3:
        """1.0 on an actuated axis, 0.0 on another, in τ's order."""
        return tuple(1.0 if a in self.actuated else 0.0 for a in AXES)

    def actuate(self, tau: Vec3) -> Vec3:
        """τ as the actuators deliver it: zero on an unactuated axis."""
        if len(self.actuated) == 3:
            return tau
        m = self.actuation_mask
        return (tau[0] * m[0], tau[1] * m[1], tau[2] * m[2])

    # ---- derived, never stored twice -------------------------------------------------
    @cached_property
    def mass_matrix_inverse(self) -> Mat3:
        Minv = np.linalg.inv(np.asarray(self.mass_matrix))
        return tuple(tuple(float(x) for x in row) for row in Minv)

    @cached_property
    def known_terms(self) -> tuple[DampingTerm, ...]:
        return tuple(t for t in self.damping if t.known)

    @cached_property
    def unknown_terms(self) -> tuple[DampingTerm, ...]:
        return tuple(t for t in self.damping if not t.known)

    @property
    def unknown_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.unknown_terms)

    @property
    def phi_u(self) -> tuple[float, ...]:
        """True values of the uncertain coefficients φ_u (the truth a simulation knows)."""
        return tuple(t.coefficient for t in self.unknown_terms)

    @cached_property
    def known_table_terms(self) -> tuple[tuple[int, int, float], ...]:
        """(row, index in regressor_table, coefficient) of each known term."""
        return tuple((t.row, t.index, t.coefficient) for t in self.known_terms)

    @cached_property
    def damping_table_terms(self) -> tuple[tuple[int, int, float], ...]:
        """(row, index in regressor_table, coefficient) of every term (the plant's)."""
        return tuple((t.row, t.index, t.coefficient) for t in self.damping)

    @cached_property
    def unknown_table_index(self) -> tuple[int, ...]:
        """Index in regressor_table of each uncertain term, in the order of φ_u."""
        return tuple(t.index for t in self.unknown_terms)

    @cached_property
    def unknown_rows(self) -> tuple[int, ...]:
        return tuple(t.row for t in self.unknown_terms)

    # ---- the terms of (6) ------------------------------------------------------------
    def mass_times(self, a: float, b: float, c: float) -> Vec3:
        """M @ (a, b, c)."""
        m = self.mass_matrix
        return (
            m[0][0] * a + m[0][1] * b + m[0][2] * c,
            m[1][0] * a + m[1][1] * b + m[1][2] * c,
            m[2][0] * a + m[2][1] * b + m[2][2] * c,
        )

    def coriolis_force(self, u: float, v: float, r: float) -> Vec3:
        """C(ν_r) ν_r.

        With p = M ν_r, Fossen's skew-symmetric 3-DOF form is
        ``C ν_r = (−p_v r, p_u r, p_v u − p_u v)``; the paper's C (Sec. 5) keeps the first
        two rows and sets the third to zero. For the paper's diagonal M this gives
        ``(−m_v r v_r, m_u r u_r, 0)`` and ``(m_v − m_u) u_r v_r`` in the third row.
        """
        m = self.mass_matrix
        pu = m[0][0] * u + m[0][1] * v + m[0][2] * r
        pv = m[1][0] * u + m[1][1] * v + m[1][2] * r
        if self.coriolis is CoriolisModel.FOSSEN:
            return (-pv * r, pu * r, pv * u - pu * v)
        return (-pv * r, pu * r, 0.0)

    def damping_total(self, u: float, v: float, r: float) -> Vec3:
        """Φ(ν_r) φ (6) with the true coefficients (the plant's damping) [N, N, N·m]."""
        tab = regressor_table(u, v, r)
        f = [0.0, 0.0, 0.0]
        for row, i, coef in self.damping_table_terms:
            f[row] += coef * tab[i]
        return (f[0], f[1], f[2])

    def damping_with(self, u: float, v: float, r: float, phi_u) -> Vec3:
        """Φ(ν_r) φ (6) with the known coefficients at their values and the uncertain ones
        at ``phi_u`` (an estimate φ̂, in the order of :attr:`unknown_names`) [N, N, N·m]."""
        tab = regressor_table(u, v, r)
        f = [0.0, 0.0, 0.0]
        for row, i, coef in self.known_table_terms:
            f[row] += coef * tab[i]
        for row, i, ph in zip(self.unknown_rows, self.unknown_table_index, phi_u, strict=True):
            f[row] += ph * tab[i]
        return (f[0], f[1], f[2])

    def regressor_matrix(self, u: float, v: float, r: float, known: bool | None = None):
        """Φ(ν_r) as a dense 3×n numpy array (for tests and analysis, not the hot loop).

        ``known=True`` gives Φ_k, ``known=False`` Φ_u, ``None`` the whole Φ.
        """
        terms = [t for t in self.damping if known is None or t.known == known]
        tab = regressor_table(u, v, r)
        out = np.zeros((3, len(terms)))
        for j, t in enumerate(terms):
            out[t.row, j] = tab[t.index]
        return out


def saturate(tau: Vec3, tau_max: Vec3) -> tuple[Vec3, tuple[bool, bool, bool]]:
    """Clip each axis of τ to ±tau_max; also say which axes were clipped.

    A non-finite τ is not clipped into range here: callers reject it before.
    """
    out = (max(-tau_max[0], min(tau_max[0], tau[0])),
           max(-tau_max[1], min(tau_max[1], tau[1])),
           max(-tau_max[2], min(tau_max[2], tau[2])))
    return out, (out[0] != tau[0], out[1] != tau[1], out[2] != tau[2])
