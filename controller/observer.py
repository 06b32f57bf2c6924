"""An observer of the water-relative velocity ν_r and the current v_c from GNSS and heading.

Pure mathematics: no clock, no I/O. Measurements arrive with their *vehicle* timestamps
(integer microseconds) and the wrench actually applied (after saturation) is given as a
piecewise-constant input; the observer never looks at a wall clock.

The model is the plant's own (8a, 8b) with the current as a slowly varying state::

    η̇      = J(ψ) ν_r + v_c                                          (8a)
    M ν̇_r = τ − C(ν_r) ν_r + Φ_k φ_k + Φ_u φ̂ + w_ν                   (8b)
    v̇_c    = w_c                                                      (random walk)

with state x = (north, east, ψ, u_r, v_r, r, v_cn, v_ce) and an extended Kalman filter
over it (``docs/observer.md`` gives the mathematics, what is proven and what is only
measured). Measurements, each optional and at its own rate:

* GNSS position (north, east) [m];
* velocity over ground (v_north, v_east) [m/s]  h = J(ψ) ν_r + v_c;
* heading ψ [rad] (innovation wrapped) and yaw rate r [rad/s], separately or together
  as ``attitude`` (ψ, r).

Why ν_r and v_c separate: only their sum J ν_r + v_c is seen by the kinematics, but the
model (8b) predicts ν_r from the applied τ, and the two errors evolve differently: an
error in v_c stays constant in the inertial frame, an error in ν_r obeys (8b) in the
body frame, where the anisotropic mass (m_u ≠ m_v), the Coriolis term and the damping
make it rotate and decay differently from a constant inertial vector as the vessel turns.

Robustness: measurements older than the filter (latency, reordering between streams)
are handled by rolling the filter back to the last snapshot before their stamp and
re-filtering the later measurements (bounded history); each update is gated on the
Mahalanobis distance of its innovation (χ² test), so a jump is rejected, not followed;
after ``gate_reset_count`` consecutive rejections of one kind the filter concludes that
it, not the sensor, is wrong, inflates its covariance and accepts the next one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .kinematics import relative_velocity_body
from .model import CoriolisModel, VesselModel, regressor_table
from .paths import wrap_angle

Vec3 = tuple[float, float, float]
N_STATES = 8
#: state layout
NORTH, EAST, PSI, U, V, R, VCN, VCE = range(N_STATES)

#: measurement kinds and their dimension
KINDS = {"position": 2, "ground_velocity": 2, "heading": 1, "yaw_rate": 1, "attitude": 2}


@dataclass(frozen=True)
class ObserverTuning:
    """Noise model of the filter (standard deviations, SI units).

    The measurement standard deviations should be those of the sensors (with a floor:
    a filter told its sensors are perfect cannot reject anything). ``force_noise_N`` is
    the model error of (8b) as a force density [N/√Hz] per axis, ``current_walk`` the
    random-walk intensity of the current [m/s/√s]: a larger one follows a varying
    current faster and a constant one more noisily.
    """

    position_std_m: float = 0.05
    ground_velocity_std_m_s: float = 0.05
    heading_std_rad: float = math.radians(0.3)
    yaw_rate_std_rad_s: float = math.radians(0.1)
    force_noise_N: Vec3 = (1.0, 1.0, 0.5)
    current_walk_m_s_sqrt_s: float = 2e-3
    initial_position_std_m: float = 1.0
    initial_heading_std_rad: float = math.radians(5.0)
    initial_velocity_std_m_s: float = 0.5
    initial_yaw_rate_std_rad_s: float = 0.05
    initial_current_std_m_s: float = 1.0
    gate_chi2: float = 25.0          # per update, whatever its dimension (≈ 5σ in 1-D)
    gate_reset_count: int = 20       # consecutive rejections of one kind → re-acquire
    history_s: float = 1.0           # how late a measurement may arrive
    max_step_s: float = 0.05         # longest integration step of the prediction
    #: estimate the uncertain damping coefficients φ_u as states too (joint estimation),
    #: starting from the given φ_u with this relative standard deviation
    estimate_damping: bool = True
    initial_damping_rel_std: float = 0.5
    damping_walk_rel_sqrt_s: float = 1e-3  # random walk of φ_u, relative to |φ_u(0)|

    def __post_init__(self) -> None:
        for name in ("position_std_m", "ground_velocity_std_m_s", "heading_std_rad",
                     "yaw_rate_std_rad_s", "initial_position_std_m", "initial_heading_std_rad",
                     "initial_velocity_std_m_s", "initial_yaw_rate_std_rad_s",
                     "initial_current_std_m_s", "gate_chi2", "max_step_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"observer {name} must be positive")
        for name in ("current_walk_m_s_sqrt_s", "history_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"observer {name} must not be negative")
        if len(self.force_noise_N) != 3 or not all(
                math.isfinite(f) and f >= 0.0 for f in self.force_noise_N):
            raise ValueError("observer force_noise_N must be three non-negative numbers")
        if self.gate_reset_count < 1:
            raise ValueError("observer gate_reset_count must be at least 1")
        object.__setattr__(self, "force_noise_N", tuple(float(f) for f in self.force_noise_N))


class ObserverSnapshot(NamedTuple):
    """The filter at one instant: time [µs], state x (8), covariance P (8×8, row-major),
    the wrench in force from then on, and the damping coefficients φ_u it uses."""

    t_us: int
    x: tuple[float, ...]
    P: tuple[float, ...]
    tau: Vec3
    phi_u: tuple[float, ...]

    def as_dict(self) -> dict:
        return {"t_us": self.t_us, "x": list(self.x), "P": list(self.P),
                "tau": list(self.tau), "phi_u": list(self.phi_u)}

    @classmethod
    def from_dict(cls, d: dict, n_u: int) -> ObserverSnapshot:
        """Inverse of :meth:`as_dict`; raises ValueError for a malformed one."""
        try:
            t_us, x, P = int(d["t_us"]), [float(v) for v in d["x"]], [float(v) for v in d["P"]]
            tau, phi = [float(v) for v in d["tau"]], [float(v) for v in d["phi_u"]]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"observer state malformed ({exc})") from None
        if (len(x) not in (N_STATES, N_STATES + n_u) or len(P) != len(x) ** 2 or len(tau) != 3
                or len(phi) != n_u):
            raise ValueError("observer state has the wrong number of entries")
        if not all(math.isfinite(v) for v in (*x, *P, *tau, *phi)):
            raise ValueError("observer state has non-finite numbers")
        return cls(t_us, tuple(x), tuple(P), tuple(tau), tuple(phi))


class Estimate(NamedTuple):
    eta: Vec3                      # (north [m], east [m], ψ [rad], wrapped)
    nu_r: Vec3                     # (u_r, v_r [m/s], r [rad/s])
    current: tuple[float, float]   # (north, east) [m/s]


@dataclass
class _Event:
    t_us: int
    seq: int
    kind: str
    z: tuple[float, ...]


class VelocityObserver:
    """Extended Kalman filter over (η, ν_r, v_c) driven by the applied τ (module docstring).

    Use: :meth:`start` once (first position fix and heading), then in any order
    :meth:`measure` (stamped measurements, possibly late), :meth:`set_input` (the
    wrench applied from a time on), :meth:`estimate` (the state predicted to a time,
    without changing the filter). ``phi_u`` are the damping coefficients the model
    uses for the uncertain terms; :meth:`set_damping` changes them (e.g. to the
    controller's φ̂).
    """

    def __init__(self, model: VesselModel, tuning: ObserverTuning = ObserverTuning(),
                 phi_u: Sequence[float] | None = None):
        self.model = model
        self.tuning = tuning
        n_u = len(model.unknown_terms)
        phi = model.phi_u if phi_u is None else tuple(float(p) for p in phi_u)
        if len(phi) != n_u:
            raise ValueError(f"phi_u needs {n_u} entries")
        self._phi_u = tuple(phi)
        self._phi0 = tuple(phi)
        self.n_p = n_u if tuning.estimate_damping else 0
        self.n = N_STATES + self.n_p
        # φ_u stays on the side of zero it starts on, within 10 |φ_u(0)| (dissipative)
        self._phi_box = tuple((min(0.0, 10.0 * p), max(0.0, 10.0 * p)) for p in phi)
        self._known = model.known_table_terms
        self._unknown = tuple(zip(model.unknown_rows, model.unknown_table_index, strict=True))
        self._M = model.mass_matrix
        self._Mi = np.asarray(model.mass_matrix_inverse)
        self._fossen = model.coriolis is CoriolisModel.FOSSEN
        qf = np.asarray(tuning.force_noise_N) ** 2
        Mi = self._Mi
        self._Q_nu = Mi @ np.diag(qf) @ Mi.T        # acceleration noise density
        Q = np.zeros((self.n, self.n))
        Q[U:R + 1, U:R + 1] = self._Q_nu
        Q[VCN, VCN] = Q[VCE, VCE] = tuning.current_walk_m_s_sqrt_s ** 2
        for j in range(self.n_p):
            Q[N_STATES + j, N_STATES + j] = (tuning.damping_walk_rel_sqrt_s * phi[j]) ** 2
        self._Q = Q  # process noise density
        self.t_us: int | None = None                 # time of the filter (last event)
        self.x = np.zeros(self.n)
        self.P = np.eye(self.n)
        self.tau: Vec3 = (0.0, 0.0, 0.0)
        self._inputs: list[tuple[int, Vec3]] = []    # (from t_us, τ), sorted, history
        self._snaps: list[tuple[_Event, tuple]] = []  # (event, (t, x, P, τ) after it)
        self._seq = 0
        self._I = np.eye(self.n)
        self.accepted = dict.fromkeys(KINDS, 0)
        self.rejected = dict.fromkeys(KINDS, 0)
        self.too_late = 0
        self.reacquired = 0
        self.reseated = 0  # fixes after a gap taken as the position (reseat)
        self._consecutive = dict.fromkeys(KINDS, 0)

    # ---- set-up and checkpoints -------------------------------------------------------
    @property
    def started(self) -> bool:
        return self.t_us is not None

    @property
    def phi_u(self) -> tuple[float, ...]:
        """The damping coefficients of the model now (estimated ones if estimate_damping)."""
        if self.n_p:
            return tuple(float(v) for v in self.x[N_STATES:])
        return self._phi_u

    def start(self, t_us: int, north: float, east: float, psi: float,
              current: tuple[float, float] = (0.0, 0.0),
              v_ground: tuple[float, float] | None = None, yaw_rate: float = 0.0) -> None:
        """Initialise at a first fix. ν_r from the ground velocity minus ``current`` if
        given, else zero; the covariance from the tuning's initial standard deviations."""
        tn = self.tuning
        x = np.zeros(self.n)
        x[N_STATES:] = self._phi_u[:self.n_p] if self.n_p else ()
        x[NORTH], x[EAST], x[PSI], x[R] = north, east, wrap_angle(psi), yaw_rate
        x[VCN], x[VCE] = current
        if v_ground is not None:
            x[U], x[V] = relative_velocity_body(psi, v_ground[0], v_ground[1], current)
        self.x = x
        self.P = np.diag([tn.initial_position_std_m ** 2] * 2
                         + [tn.initial_heading_std_rad ** 2]
                         + [tn.initial_velocity_std_m_s ** 2] * 2
                         + [tn.initial_yaw_rate_std_rad_s ** 2]
                         + [tn.initial_current_std_m_s ** 2] * 2
                         + [max(1e-12, (tn.initial_damping_rel_std * p) ** 2)
                            for p in self._phi0[:self.n_p]])
        self.t_us = int(t_us)
        self._inputs = [(self.t_us, self.tau)]
        self._snaps = []

    def snapshot(self) -> ObserverSnapshot:
        if self.t_us is None:
            raise ValueError("observer not started")
        return ObserverSnapshot(self.t_us, tuple(float(v) for v in self.x),
                                tuple(float(v) for v in self.P.ravel()), self.tau,
                                self._phi_u)

    def restore(self, snap: ObserverSnapshot) -> None:
        """Continue from a snapshot (a checkpoint); the history of late measurements is
        lost (a measurement older than the snapshot is counted as too late)."""
        if len(snap.phi_u) != len(self._phi_u) or len(snap.x) != self.n:
            raise ValueError("observer snapshot has other damping terms or states")
        P = np.asarray(snap.P, dtype=float).reshape(self.n, self.n)
        self.x = np.asarray(snap.x, dtype=float)
        self.P = 0.5 * (P + P.T)
        self.t_us = int(snap.t_us)
        self.tau = tuple(snap.tau)
        self._phi_u = tuple(snap.phi_u)
        self._inputs = [(self.t_us, self.tau)]
        self._snaps = []

    def reseat(self, t_us: int, north: float, east: float,
               v_ground: tuple[float, float] | None = None) -> None:
        """Take a fix after a gap as the truth of position (and, with ``v_ground``, of
        ν_r = Jᵀ(v_ground − v̂_c)): for a fix the gate rejected because the model ran without
        measurements on an input it could not know (a link cut: the firmware held its last
        command while the bridge told the observer zero). The filter is predicted to
        ``t_us``; heading, yaw rate, current and damping are kept with their covariance;
        position and ν_r get the sensors' variance (position_std_m, and
        initial_velocity_std_m_s for ν_r), their cross terms zero, so that neither the
        current nor the damping is pulled by the gap's error (what re-acquiring after
        ``gate_reset_count`` rejections, P × 10, does). Late measurements older than the
        fix are then too late (as after :meth:`restore`)."""
        if self.t_us is None:
            raise ValueError("observer not started")
        t_us = int(t_us)
        x, P = self.x, self.P
        if t_us > self.t_us:
            x, P, self.tau = self._propagate(x.copy(), P.copy(), self.t_us, t_us)
            self.t_us = t_us
        x, P = x.copy(), P.copy()
        x[NORTH], x[EAST] = float(north), float(east)
        tn = self.tuning
        idx = [NORTH, EAST]
        if v_ground is not None:
            x[U], x[V] = relative_velocity_body(float(x[PSI]), v_ground[0], v_ground[1],
                                                (float(x[VCN]), float(x[VCE])))
            idx += [U, V]
        P[idx, :] = 0.0
        P[:, idx] = 0.0
        P[NORTH, NORTH] = P[EAST, EAST] = tn.position_std_m ** 2
        if v_ground is not None:
            P[U, U] = P[V, V] = tn.initial_velocity_std_m_s ** 2
        self.x, self.P = x, P
        self._inputs = [(self.t_us, self.tau)] + [i for i in self._inputs if i[0] > self.t_us]
        self._snaps = []
        self._consecutive = dict.fromkeys(KINDS, 0)
        self.reseated += 1

    def set_damping(self, phi_u: Sequence[float]) -> None:
        """Use these coefficients for the uncertain damping terms from now on (ignored
        while the observer estimates them itself)."""
        phi = tuple(float(p) for p in phi_u)
        if len(phi) != len(self._phi_u):
            raise ValueError(f"phi_u needs {len(self._phi_u)} entries")
        self._phi_u = phi

    def set_input(self, t_us: int, tau: Vec3) -> None:
        """The wrench applied from ``t_us`` on (the saturated one, as the actuators got it)."""
        tau = (float(tau[0]), float(tau[1]), float(tau[2]))
        t_us = int(t_us)
        inp = self._inputs
        while inp and inp[-1][0] >= t_us:  # a newer command replaces a later one
            inp.pop()
        inp.append((t_us, tau))
        if self.t_us is not None and t_us <= self.t_us:
            self.tau = tau

    # ---- the model --------------------------------------------------------------------
    def _nu_dot(self, u: float, v: float, r: float, tau: Vec3, phi) -> np.ndarray:
        M = self._M
        pu = M[0][0] * u + M[0][1] * v + M[0][2] * r
        pv = M[1][0] * u + M[1][1] * v + M[1][2] * r
        c2 = pv * u - pu * v if self._fossen else 0.0
        tab = regressor_table(u, v, r)
        f = [tau[0] + pv * r, tau[1] - pu * r, tau[2] - c2]
        for row, i, coef in self._known:
            f[row] += coef * tab[i]
        for (row, i), coef in zip(self._unknown, phi, strict=True):
            f[row] += coef * tab[i]
        return self._Mi @ np.asarray(f)

    def _phi(self, x: np.ndarray):
        return x[N_STATES:] if self.n_p else self._phi_u

    def _f(self, x: np.ndarray, tau: Vec3) -> np.ndarray:
        c, s = math.cos(x[PSI]), math.sin(x[PSI])
        u, v, r = x[U], x[V], x[R]
        nd = self._nu_dot(u, v, r, tau, self._phi(x))
        out = np.zeros(self.n)
        out[:6] = (c * u - s * v + x[VCN], s * u + c * v + x[VCE], r, nd[0], nd[1], nd[2])
        return out

    def _jacobian(self, x: np.ndarray, tau: Vec3) -> np.ndarray:
        A = np.zeros((self.n, self.n))
        phi = self._phi(x)
        c, s = math.cos(x[PSI]), math.sin(x[PSI])
        u, v = x[U], x[V]
        A[NORTH, PSI], A[NORTH, U], A[NORTH, V], A[NORTH, VCN] = -s * u - c * v, c, -s, 1.0
        A[EAST, PSI], A[EAST, U], A[EAST, V], A[EAST, VCE] = c * u - s * v, s, c, 1.0
        A[PSI, R] = 1.0
        nu = [x[U], x[V], x[R]]
        for j in range(3):  # central differences of (8b): any C, any damping regressors
            h = 1e-6 * max(1.0, abs(nu[j]))
            a, b = list(nu), list(nu)
            a[j] += h
            b[j] -= h
            A[U:R + 1, U + j] = (self._nu_dot(*a, tau, phi)
                                 - self._nu_dot(*b, tau, phi)) / (2.0 * h)
        if self.n_p:  # ∂ν̇/∂φ_j = M⁻¹ e_row(j) · regressor_j(ν_r)
            tab = regressor_table(x[U], x[V], x[R])
            for j, (row, i) in enumerate(self._unknown):
                A[U:R + 1, N_STATES + j] = self._Mi[:, row] * tab[i]
        return A

    def _rk4(self, x: np.ndarray, tau: Vec3, h: float) -> np.ndarray:
        k1 = self._f(x, tau)
        k2 = self._f(x + 0.5 * h * k1, tau)
        k3 = self._f(x + 0.5 * h * k2, tau)
        k4 = self._f(x + h * k3, tau)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def _segments(self, t0_us: int, t1_us: int) -> tuple[list, Vec3]:
        """The (duration [s], τ) pieces of [t0, t1], τ held between its changes, and the
        wrench in force at t1."""
        tau = self.tau
        changes = []
        for tc, tv in self._inputs:
            if tc <= t0_us:
                tau = tv
            elif tc <= t1_us:
                changes.append((tc, tv))
        out, t = [], t0_us
        for tc, tv in changes:
            if tc > t:
                out.append(((tc - t) / 1e6, tau))
            t, tau = tc, tv
        if t1_us > t:
            out.append(((t1_us - t) / 1e6, tau))
        return out, tau

    def _propagate(self, x: np.ndarray, P: np.ndarray | None, t0_us: int, t1_us: int):
        hmax = self.tuning.max_step_s
        segments, tau_end = self._segments(t0_us, t1_us)
        for dur, tau in segments:
            n = max(1, math.ceil(dur / hmax - 1e-9))
            h = dur / n
            for _ in range(n):
                if P is not None:
                    A = self._jacobian(x, tau)
                    Ah = A * h
                    F = self._I + Ah + 0.5 * Ah @ Ah
                    P = F @ P @ F.T + self._Q * h
                x = self._rk4(x, tau, h)
        return x, P, tau_end

    # ---- measurements -----------------------------------------------------------------
    def _h(self, kind: str, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H = np.zeros((KINDS[kind], self.n))
        if kind == "position":
            H[0, NORTH] = H[1, EAST] = 1.0
            return np.array([x[NORTH], x[EAST]]), H
        if kind == "heading":
            H[0, PSI] = 1.0
            return np.array([x[PSI]]), H
        if kind == "yaw_rate":
            H[0, R] = 1.0
            return np.array([x[R]]), H
        if kind == "attitude":
            H[0, PSI] = H[1, R] = 1.0
            return np.array([x[PSI], x[R]]), H
        c, s = math.cos(x[PSI]), math.sin(x[PSI])
        u, v = x[U], x[V]
        H[0, PSI], H[0, U], H[0, V], H[0, VCN] = -s * u - c * v, c, -s, 1.0
        H[1, PSI], H[1, U], H[1, V], H[1, VCE] = c * u - s * v, s, c, 1.0
        return np.array([c * u - s * v + x[VCN], s * u + c * v + x[VCE]]), H

    def _R(self, kind: str) -> np.ndarray:
        tn = self.tuning
        if kind == "attitude":
            return np.diag([tn.heading_std_rad ** 2, tn.yaw_rate_std_rad_s ** 2])
        std = {"position": tn.position_std_m, "ground_velocity": tn.ground_velocity_std_m_s,
               "heading": tn.heading_std_rad, "yaw_rate": tn.yaw_rate_std_rad_s}[kind]
        return np.eye(KINDS[kind]) * std ** 2

    def _update(self, ev: _Event) -> bool:
        """Predict to the event and apply it (gated); the filter moves to its time."""
        x, P, tau = self._propagate(self.x, self.P, self.t_us, ev.t_us)
        self.t_us, self.tau = ev.t_us, tau
        hx, H = self._h(ev.kind, x)
        y = np.asarray(ev.z) - hx
        if ev.kind in ("heading", "attitude"):
            y[0] = wrap_angle(y[0])
        Rm = self._R(ev.kind)
        S = H @ P @ H.T + Rm
        Si = np.linalg.inv(S)
        d2 = float(y @ Si @ y)
        ok = d2 <= self.tuning.gate_chi2
        if not ok:
            self._consecutive[ev.kind] += 1
            if self._consecutive[ev.kind] >= self.tuning.gate_reset_count:
                # the filter, not the sensor, is off: open up what this sensor sees
                self.reacquired += 1
                for i in np.nonzero(H.any(axis=0))[0]:
                    P[i, :] *= 10.0
                    P[:, i] *= 10.0
                S = H @ P @ H.T + Rm
                Si = np.linalg.inv(S)
                ok = True
        if ok:
            self._consecutive[ev.kind] = 0
            K = P @ H.T @ Si
            x = x + K @ y
            x[PSI] = wrap_angle(x[PSI])
            for j, (lo, hi) in enumerate(self._phi_box[:self.n_p]):
                x[N_STATES + j] = min(hi, max(lo, x[N_STATES + j]))
            IKH = self._I - K @ H
            P = IKH @ P @ IKH.T + K @ Rm @ K.T
            self.accepted[ev.kind] += 1
        else:
            self.rejected[ev.kind] += 1
        self.x, self.P = x, 0.5 * (P + P.T)
        return ok

    def measure(self, t_us: int, kind: str, z: Sequence[float]) -> str:
        """Apply a stamped measurement. Returns "accepted", "rejected" (gated out),
        "too_late" (older than the history) or "not_started"."""
        if kind not in KINDS:
            raise ValueError(f"unknown measurement kind {kind!r}")
        z = tuple(float(v) for v in z)
        if len(z) != KINDS[kind]:
            raise ValueError(f"{kind} has {KINDS[kind]} components")
        if self.t_us is None:
            return "not_started"
        t_us = int(t_us)
        self._seq += 1
        ev = _Event(t_us, self._seq, kind, z)
        if t_us >= self.t_us:
            ok = self._update(ev)
            self._remember(ev)
            return "accepted" if ok else "rejected"
        # Late: roll back to the last snapshot not after it, re-filter what followed.
        later, self._popped = [], []
        while self._snaps and self._snaps[-1][1][0] > t_us:
            item = self._snaps.pop()
            self._popped.insert(0, item)
            later.append(item[0])
        if not self._snaps:  # older than the history: the filter stays as it was
            self.too_late += 1
            self._snaps.extend(self._popped)
            return "too_late"
        prev = self._snaps[-1][1]
        self._load(prev)
        ok = self._update(ev)
        self._remember(ev)
        for e in reversed(later):
            self._update(e)
            self._remember(e)
        return "accepted" if ok else "rejected"

    def _load(self, snap: tuple) -> None:
        self.t_us, x, P, self.tau = snap
        self.x, self.P = x.copy(), P.copy()

    def _remember(self, ev: _Event) -> None:
        self._snaps.append((ev, (self.t_us, self.x.copy(), self.P.copy(), self.tau)))
        horizon = self.t_us - round(self.tuning.history_s * 1e6)
        # keep one snapshot at or before the horizon to roll back to
        snaps = self._snaps
        k = 0
        while k + 1 < len(snaps) and snaps[k + 1][1][0] <= horizon:
            k += 1
        if k:
            del snaps[:k]
        inp = self._inputs
        while len(inp) > 1 and inp[1][0] <= horizon:
            inp.pop(0)

    # ---- output -----------------------------------------------------------------------
    def estimate(self, t_us: int) -> Estimate:
        """The state predicted to ``t_us`` (≥ the filter's time: extrapolated with the
        inputs given; earlier: the filter's own state). Does not change the filter."""
        if self.t_us is None:
            raise ValueError("observer not started")
        x = self.x
        if t_us > self.t_us:
            x, _, _ = self._propagate(x.copy(), None, self.t_us, int(t_us))
        return Estimate((float(x[NORTH]), float(x[EAST]), wrap_angle(float(x[PSI]))),
                        (float(x[U]), float(x[V]), float(x[R])),
                        (float(x[VCN]), float(x[VCE])))

    def std(self) -> tuple[float, ...]:
        """Standard deviations of the state estimate (diagonal of P)."""
        return tuple(math.sqrt(max(0.0, float(v))) for v in np.diag(self.P))
