"""The sampled closed loop of :mod:`sim.runner`, vectorised over N scenarios.

Same loop as :func:`sim.runner.sampled_steps` — plant RK4 at the plant rate, the adaptive
controller's Heun step at the control rate with zero-order hold on τ, saturation at
``tau_max``, the anti-windup filter and the box projection of v̂_c and φ̂ — with every
quantity a numpy array of shape (N,): one element per scenario. Each operation is the
scalar code's operation, in the same order, on float64, so each scenario's trajectory
equals the scalar loop's to round-off (``tests/test_batch.py`` compares them, with
saturation and active projection).

Scenarios in one batch may differ in every number (current, initial state, estimates,
true coefficients, gains, bounds, path and speed parameters, actuator limits); they
must share a *structure* (:func:`structure_key`): path and speed types, Coriolis model,
which damping terms exist and which are estimated, rates, duration and sample period.
:func:`supported` says whether a scenario can run here at all (the adaptive controller,
constant current, the bundled path and speed types); anything else goes to the scalar
runner.

The per-step Python overhead is O(1) in N: about 1500 numpy operations per control
step (20 plant derivative evaluations, 2 controller evaluations) on (N,) arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.adaptive import AdaptivePathFollower
from controller.model import CoriolisModel
from controller.paths import (
    Circle,
    ConstantSpeed,
    LemniscateBernoulli,
    LemniscateGerono,
    SinusoidalSpeed,
    StraightLine,
    _quotient_derivatives,  # elementwise: the same arithmetic on (N,) arrays
)
from sim.metrics import CONVERGED_POS_ERR_M
from sim.plant import Plant

from .scenario import Scenario

PATHS = (LemniscateBernoulli, LemniscateGerono, Circle, StraightLine)
SPEEDS = (ConstantSpeed, SinusoidalSpeed)
TWO_PI = 2.0 * math.pi
WINDOW_S = 100.0  # the summary's "last window" (sim.metrics.summarize)


def supported(scenario: Scenario) -> str | None:
    """None if the batch engine runs this scenario exactly, else the reason it cannot."""
    ctrl = scenario.controller
    if type(ctrl) is not AdaptivePathFollower:
        return f"controller {type(ctrl).__name__} (batch runs AdaptivePathFollower only)"
    if type(ctrl.path) not in PATHS:
        return f"path {type(ctrl.path).__name__}"
    if type(ctrl.speed) not in SPEEDS:
        return f"speed assignment {type(ctrl.speed).__name__}"
    if getattr(scenario, "current_model", None) is not None:
        return "time-varying current"
    plant = scenario.plant
    if type(plant) is not Plant or len(tuple(plant.current_ned)) != 2 \
            or getattr(plant, "current", None) is not None:
        return "plant other than a constant current"
    if ctrl.model is not scenario.model and ctrl.model != scenario.model:
        return "controller model differs from the plant's"
    return None


def _diagonal(M) -> bool:
    return all(M[i][j] == 0.0 for i in range(3) for j in range(3) if i != j)


def structure_key(scenario: Scenario, duration_s: float | None = None) -> tuple:
    """Scenarios with equal keys can share a batch."""
    m = scenario.model
    c = scenario.controller
    T = scenario.duration_s if duration_s is None else float(duration_s)
    return (type(c.path).__name__, type(c.speed).__name__, m.coriolis.value,
            _diagonal(m.mass_matrix) and _diagonal(m.mass_matrix_inverse),
            tuple((t.row, t.index, t.known) for t in m.damping),
            scenario.control_rate_hz, scenario.plant_steps_per_control,
            scenario.sample_period_s, T)


def _col(values) -> np.ndarray:
    return np.array(values, dtype=float)


# ---- paths and speeds on arrays (controller/paths.py, operation for operation) ----------

def _heading_point(x, y, x1, y1, x2, y2, x3, y3, offset, has_offset):
    q = x1 * x1 + y1 * y1
    psi = np.arctan2(y1, x1) + offset
    if has_offset:
        psi = np.where(offset != 0.0, np.arctan2(np.sin(psi), np.cos(psi)), psi)
    n = x1 * y2 - y1 * x2
    psi_g = n / q
    dq = 2.0 * (x1 * x2 + y1 * y2)
    psi_gg = (x1 * y3 - y1 * x3) / q - psi_g * dq / q
    return x, y, psi, x1, y1, psi_g, x2, y2, psi_gg


class _BatchPath:
    def __init__(self, paths):
        kind = type(paths[0])
        self.kind = kind
        if kind is LemniscateBernoulli or kind is LemniscateGerono:
            self.a = _col([p.a_m for p in paths])
            self.cn = _col([p.center_north_m for p in paths])
            self.ce = _col([p.center_east_m for p in paths])
            self.k1, self.k2, self.k3 = 1.0 / self.a, 1.0 / (self.a * self.a), \
                1.0 / (self.a * self.a * self.a)
        elif kind is Circle:
            self.R = _col([p.radius_m for p in paths])
            self.cn = _col([p.center_north_m for p in paths])
            self.ce = _col([p.center_east_m for p in paths])
            self.d = _col([1.0 if p.clockwise else -1.0 for p in paths])
        else:
            course = [p.course_rad for p in paths]
            self.c = _col([math.cos(a) for a in course])
            self.s = _col([math.sin(a) for a in course])
            self.n0 = _col([p.start_north_m for p in paths])
            self.e0 = _col([p.start_east_m for p in paths])
        self.off = _col([p.heading_offset_rad for p in paths])
        self.has_off = bool(np.any(self.off != 0.0))

    def evaluate(self, g):
        kind, off, ho = self.kind, self.off, self.has_off
        if kind is LemniscateBernoulli:
            a = self.a
            th = g / a
            s, c = np.sin(th), np.cos(th)
            s2, c2 = 2.0 * s * c, c * c - s * s
            D = 1.0 + s * s
            Dd = (D, s2, 2.0 * c2, -4.0 * s2)
            Nx = (a * c, -a * s, -a * c, a * s)
            Ny = (0.5 * a * s2, a * c2, -2.0 * a * s2, -4.0 * a * c2)
            x0, x1, x2, x3 = _quotient_derivatives(Nx, Dd)
            y0, y1, y2, y3 = _quotient_derivatives(Ny, Dd)
            k1, k2, k3 = self.k1, self.k2, self.k3
            return _heading_point(x0 + self.cn, y0 + self.ce, x1 * k1, y1 * k1, x2 * k2,
                                  y2 * k2, x3 * k3, y3 * k3, off, ho)
        if kind is LemniscateGerono:
            a = self.a
            th = g / a
            s, c = np.sin(th), np.cos(th)
            s2, c2 = 2.0 * s * c, c * c - s * s
            aa = a * a
            return _heading_point(a * c + self.cn, 0.5 * a * s2 + self.ce, -s, c2,
                                  -c / a, -2.0 * s2 / a, s / aa, -4.0 * c2 / aa, off, ho)
        if kind is Circle:
            R, d = self.R, self.d
            th = g / R
            s, c = np.sin(th), np.cos(th)
            RR = R * R
            return _heading_point(self.cn + R * c, self.ce + d * R * s, -s, d * c,
                                  -c / R, -d * s / R, s / RR, -d * c / RR, off, ho)
        z = np.zeros_like(g)
        return _heading_point(self.n0 + g * self.c, self.e0 + g * self.s,
                              self.c + z, self.s + z, z, z, z, z, off, ho)


class _BatchSpeed:
    def __init__(self, speeds):
        self.kind = type(speeds[0])
        self.v0 = _col([s.v0_m_s for s in speeds])
        if self.kind is SinusoidalSpeed:
            self.A = _col([s.amplitude_m_s for s in speeds])
            self.k = _col([s.k_rad_per_m for s in speeds])
            self.Ak = self.A * self.k

    def evaluate(self, g):
        if self.kind is ConstantSpeed:
            return self.v0, 0.0
        kg = self.k * g
        return self.v0 + self.A * np.sin(kg), self.Ak * np.cos(kg)


def _wrap(a):
    return np.remainder(a + math.pi, TWO_PI) - math.pi


# ---- the batch -------------------------------------------------------------------------

@dataclass
class BatchResult:
    """Per-scenario figures of :func:`sim.metrics.summarize` (arrays of shape (N,))."""

    metrics: dict[str, np.ndarray]
    unknown_names: tuple[str, ...]
    t: np.ndarray                          # row times
    plant_rows: np.ndarray | None = None   # (N, rows, 6) plant state at each row (record=True)
    pos_err_rows: np.ndarray | None = None  # (N, rows)


class Batch:
    """N scenarios of one structure, as arrays; :meth:`run` runs the sampled loop."""

    def __init__(self, scenarios: list[Scenario], duration_s: float | None = None):
        if not scenarios:
            raise ValueError("a batch needs at least one scenario")
        for sc in scenarios:
            why = supported(sc)
            if why:
                raise ValueError(f"not supported by the batch engine: {why}")
        key = structure_key(scenarios[0], duration_s)
        if any(structure_key(sc, duration_s) != key for sc in scenarios[1:]):
            raise ValueError("scenarios of one batch must share a structure (structure_key)")
        s0 = scenarios[0]
        self.n = len(scenarios)
        self.T = s0.duration_s if duration_s is None else float(duration_s)
        m0 = s0.model
        self.diag = key[3]
        self.fossen = m0.coriolis is CoriolisModel.FOSSEN
        # Damping structure: (row, table index) of every term, known ones, unknown ones.
        self.all_terms = [(t.row, t.index) for t in m0.damping]
        self.known_terms = [(t.row, t.index) for t in m0.known_terms]
        self.unknown_idx = list(m0.unknown_table_index)
        self.unknown_rows = list(m0.unknown_rows)
        self.n_u = len(self.unknown_idx)
        self.unknown_names = m0.unknown_names
        self.needed = sorted({i for _, i in self.all_terms})

        def per(f):
            return _col([f(sc) for sc in scenarios])

        self.M = [per(lambda sc, i=i: sc.model.mass_matrix[i // 3][i % 3]) for i in range(9)]
        self.Mi = [per(lambda sc, i=i: sc.model.mass_matrix_inverse[i // 3][i % 3])
                   for i in range(9)]
        self.coef_all = [per(lambda sc, j=j: sc.model.damping[j].coefficient)
                         for j in range(len(self.all_terms))]
        self.coef_known = [per(lambda sc, j=j: sc.model.known_terms[j].coefficient)
                           for j in range(len(self.known_terms))]
        self.tm = [per(lambda sc, i=i: sc.model.tau_max[i]) for i in range(3)]
        self.current = [per(lambda sc, i=i: sc.current_ned[i]) for i in range(2)]
        g = [sc.controller.gains for sc in scenarios]
        self.K1 = [_col([x.K1[i] for x in g]) for i in range(3)]
        self.K2 = [_col([x.K2[i] for x in g]) for i in range(3)]
        self.lam = _col([x.lam for x in g])
        self.lam_beta = _col([x.lam * x.beta for x in g])
        self.Sigma1 = [_col([x.Sigma1[i] for x in g]) for i in range(2)]
        self.Gamma = [_col([x.Gamma[j] for x in g]) for j in range(self.n_u)]
        self.vc_max = per(lambda sc: sc.controller.vc_hat_max_m_s)
        # |γ̇| bound of the controller's projection, where the controller has one
        self.gd_max = per(lambda sc: getattr(sc.controller, "gamma_dot_max", math.inf))
        self.gd_bounded = bool(np.any(np.isfinite(self.gd_max)))
        self.lo = [per(lambda sc, j=j: sc.controller.phi_hat_bounds[j][0])
                   for j in range(self.n_u)]
        self.hi = [per(lambda sc, j=j: sc.controller.phi_hat_bounds[j][1])
                   for j in range(self.n_u)]
        self.path = _BatchPath([sc.controller.path for sc in scenarios])
        self.speed = _BatchSpeed([sc.controller.speed for sc in scenarios])
        self.xp0 = [per(lambda sc, i=i: sc.initial_plant_state[i]) for i in range(6)]
        self.xc0 = [per(lambda sc, i=i: sc.initial_controller_state.as_tuple()[i])
                    for i in range(10 + self.n_u)]
        self.phi_true = [per(lambda sc, j=j: sc.model.phi_u[j]) for j in range(self.n_u)]
        self.control_rate_hz = s0.control_rate_hz
        self.n_sub = s0.plant_steps_per_control
        self.per_sample = s0.controls_per_sample

    # -- M times a vector, skipping the zero entries of a diagonal M --------------------
    def _mv(self, M, a, b, c):
        if self.diag:
            return M[0] * a, M[4] * b, M[8] * c
        return (M[0] * a + M[1] * b + M[2] * c, M[3] * a + M[4] * b + M[5] * c,
                M[6] * a + M[7] * b + M[8] * c)

    def _table(self, u, v, r):
        """The needed entries of controller.model.regressor_table."""
        tab = {}
        for i in self.needed:
            if i == 0:
                tab[0] = u
            elif i == 1:
                tab[1] = np.abs(u) * u
            elif i == 2:
                tab[2] = v
            elif i == 3:
                tab[3] = np.abs(v) * v
            elif i == 4:
                tab[4] = np.abs(r) * v
            elif i == 5:
                tab[5] = r
            elif i == 6:
                tab[6] = np.abs(r) * r
            else:
                tab[7] = v * v
        return tab

    # -- the plant (sim/plant.py) ----------------------------------------------------------
    def _plant_f(self, x, tau):
        _, _, psi, u, v, r = x
        c, s = np.cos(psi), np.sin(psi)
        M = self.M
        if self.diag:
            pu, pv = M[0] * u, M[4] * v
        else:
            pu = M[0] * u + M[1] * v + M[2] * r
            pv = M[3] * u + M[4] * v + M[5] * r
        Cn = (-pv * r, pu * r, pv * u - pu * v if self.fossen else 0.0)
        tab = self._table(u, v, r)
        D = [0.0, 0.0, 0.0]
        for (row, i), coef in zip(self.all_terms, self.coef_all, strict=True):
            D[row] = D[row] + coef * tab[i]
        f0 = tau[0] - Cn[0] + D[0]
        f1 = tau[1] - Cn[1] + D[1]
        f2 = tau[2] - Cn[2] + D[2]
        a0, a1, a2 = self._mv(self.Mi, f0, f1, f2)
        return (c * u - s * v + self.current[0], s * u + c * v + self.current[1], r,
                a0, a1, a2)

    def _rk4(self, x, tau, dt):
        f = self._plant_f
        k1 = f(x, tau)
        h = 0.5 * dt
        k2 = f([a + h * b for a, b in zip(x, k1, strict=True)], tau)
        k3 = f([a + h * b for a, b in zip(x, k2, strict=True)], tau)
        k4 = f([a + dt * b for a, b in zip(x, k3, strict=True)], tau)
        d6 = dt / 6.0
        return [a + d6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]

    # -- the controller (controller/adaptive.py, AdaptivePathFollower.evaluate) ----------
    def _ctrl(self, x, meas, diagnostics, pre):
        M, Mi = self.M, self.Mi
        K1a, K1b, K1c = self.K1
        K2a, K2b, K2c = self.K2
        n_u = self.n_u
        gamma, gamma_dot, vcn, vce = x[0], x[1], x[2], x[3]
        phi_hat = x[4:4 + n_u]
        xi_a, xi_b, xi_c, chi_a, chi_b, chi_c = x[4 + n_u:10 + n_u]
        xn, ye, psi, u, v, r = meas
        px, py, ppsi, x_g, y_g, psi_g, x_gg, y_gg, psi_gg = self.path.evaluate(gamma)
        vd, vdg = self.speed.evaluate(gamma)
        c, s, tab = pre  # depend on the measurement only: shared by both evaluations
        e0, e1, e2 = xn - px, ye - py, _wrap(psi - ppsi)
        z1a, z1b, z1c = c * e0 + s * e1, -s * e0 + c * e1, e2
        zeta = gamma_dot - vd
        w0, w1, w2 = vcn - x_g * vd, vce - y_g * vd, -psi_g * vd
        wa, wb, wc = c * w0 + s * w1, -s * w0 + c * w1, w2
        al_a, al_b, al_c = -wa - K1a * z1a, -wb - K1b * z1b, -wc - K1c * z1c
        z2a, z2b, z2c = u - al_a, v - al_b, r - al_c
        z1ba, z1bb = z1a - xi_a, z1b - xi_b
        zba, zbb, zbc = z2a - chi_a, z2b - chi_b, z2c - chi_c
        Mzb0, Mzb1, Mzb2 = self._mv(M, zba, zbb, zbc)
        qa, qb = z1ba + K1a * Mzb0, z1bb + K1b * Mzb1
        rho0, rho1 = c * qa - s * qb, s * qa + c * qb
        dvcn, dvce = self.Sigma1[0] * rho0, self.Sigma1[1] * rho1
        b = self.vc_max
        dvcn = np.where(((vcn >= b) & (dvcn > 0.0)) | ((vcn <= -b) & (dvcn < 0.0)), 0.0, dvcn)
        dvce = np.where(((vce >= b) & (dvce > 0.0)) | ((vce <= -b) & (dvce < 0.0)), 0.0, dvce)
        jvc_a, jvc_b = c * vcn + s * vce, -s * vcn + c * vce
        jdv_a, jdv_b = c * dvcn + s * dvce, -s * dvcn + c * dvce
        sig_a = -K1a * (u + r * z1b + jvc_a) - r * wb - jdv_a
        sig_b = -K1b * (v - r * z1a + jvc_b) + r * wa - jdv_b
        sig_c = -K1c * r
        ja, jb = c * x_g + s * y_g, -s * x_g + c * y_g
        h0 = x_gg * vd + x_g * vdg
        h1 = y_gg * vd + y_g * vdg
        h2 = psi_gg * vd + psi_g * vdg
        ag_a = K1a * ja + c * h0 + s * h1
        ag_b = K1b * jb - s * h0 + c * h1
        ag_c = K1c * psi_g + h2
        if self.diag:
            pu, pv = M[0] * u, M[4] * v
        else:
            pu = M[0] * u + M[1] * v + M[2] * r
            pv = M[3] * u + M[4] * v + M[5] * r
        Cn2 = pv * u - pu * v if self.fossen else 0.0
        D = [0.0, 0.0, 0.0]
        for (row, i), coef in zip(self.known_terms, self.coef_known, strict=True):
            D[row] = D[row] + coef * tab[i]
        regs = [tab[i] for i in self.unknown_idx]
        rows = self.unknown_rows
        for j in range(n_u):
            D[rows[j]] = D[rows[j]] + regs[j] * phi_hat[j]
        m0, m1, m2 = sig_a + ag_a * vd, sig_b + ag_b * vd, sig_c + ag_c * vd
        if self.diag:
            t0 = -z1a - K2a * z2a - pv * r - D[0] + M[0] * m0
            t1 = -z1b - K2b * z2b + pu * r - D[1] + M[4] * m1
            t2 = -z1c - K2c * z2c + Cn2 - D[2] + M[8] * m2
        else:
            t0 = -z1a - K2a * z2a - pv * r - D[0] + M[0] * m0 + M[1] * m1 + M[2] * m2
            t1 = -z1b - K2b * z2b + pu * r - D[1] + M[3] * m0 + M[4] * m1 + M[5] * m2
            t2 = -z1c - K2c * z2c + Cn2 - D[2] + M[6] * m0 + M[7] * m1 + M[8] * m2
        tm = self.tm
        d0 = np.maximum(-tm[0], np.minimum(tm[0], t0)) - t0
        d1 = np.maximum(-tm[1], np.minimum(tm[1], t1)) - t1
        d2 = np.maximum(-tm[2], np.minimum(tm[2], t2)) - t2
        f0 = d0 - K2a * chi_a - xi_a
        f1 = d1 - K2b * chi_b - xi_b
        f2 = d2 - K2c * chi_c - xi_c
        jx0, jx1 = c * xi_a - s * xi_b, s * xi_a + c * xi_b
        mu = (-(x_g * (e0 - jx0) + y_g * (e1 - jx1) + psi_g * (e2 - xi_c))
              - (ag_a * Mzb0 + ag_b * Mzb1 + ag_c * Mzb2))
        gamma_ddot = -self.lam * zeta - self.lam_beta * mu + vdg * gamma_dot
        if self.gd_bounded:
            gm = self.gd_max
            gamma_ddot = np.where(((gamma_dot >= gm) & (gamma_ddot > 0.0))
                                  | ((gamma_dot <= -gm) & (gamma_ddot < 0.0)), 0.0, gamma_ddot)
        zb = (zba, zbb, zbc)
        rates = [gamma_dot, gamma_ddot, dvcn, dvce]
        for j in range(n_u):
            rate = self.Gamma[j] * regs[j] * zb[rows[j]]
            ph = phi_hat[j]
            rate = np.where(((ph >= self.hi[j]) & (rate > 0.0))
                            | ((ph <= self.lo[j]) & (rate < 0.0)), 0.0, rate)
            rates.append(rate)
        a0, a1, a2 = self._mv(Mi, f0, f1, f2)
        rates += (r * xi_b - K1a * xi_a + chi_a, -r * xi_a - K1b * xi_b + chi_b,
                  -K1c * xi_c + chi_c, a0, a1, a2)
        tau = (t0, t1, t2)
        if not diagnostics:
            return tau, rates, None
        return tau, rates, (np.hypot(e0, e1), e2)

    def _ctrl_step(self, x0, meas, dt):
        psi = meas[2]
        pre = (np.cos(psi), np.sin(psi), self._table(meas[3], meas[4], meas[5]))
        tau, f0, diag = self._ctrl(x0, meas, True, pre)
        x1 = [a + dt * b for a, b in zip(x0, f0, strict=True)]
        _, f1, _ = self._ctrl(x1, meas, False, pre)
        h = 0.5 * dt
        xn = [a + h * (b + d) for a, b, d in zip(x0, f0, f1, strict=True)]
        if self.gd_bounded:
            xn[1] = np.minimum(self.gd_max, np.maximum(-self.gd_max, xn[1]))
        b = self.vc_max
        xn[2] = np.minimum(b, np.maximum(-b, xn[2]))
        xn[3] = np.minimum(b, np.maximum(-b, xn[3]))
        for j in range(self.n_u):
            xn[4 + j] = np.minimum(self.hi[j], np.maximum(self.lo[j], xn[4 + j]))
        return tau, xn, diag

    # -- the loop (sim.runner.sampled_steps) and the summary's figures ---------------------
    def run(self, *, record: bool = False, diverged_pos_err_m: float = 1e4) -> BatchResult:
        dt_c = 1.0 / self.control_rate_hz
        dt_p = dt_c / self.n_sub
        n_steps = round(self.T * self.control_rate_hz)
        per = self.per_sample
        row_ks = list(range(0, n_steps + 1, per))
        t_rows = [k * dt_c for k in row_ks]
        t_end = t_rows[-1]
        n_rows = len(row_ks)
        N = self.n
        xp = [a.copy() for a in self.xp0]
        xc = [a.copy() for a in self.xc0]
        thr = CONVERGED_POS_ERR_M
        last_bad = np.full(N, -1)
        ss_win = np.zeros(N)
        n_win = 0
        max_win = np.full(N, -np.inf)
        max_all = np.full(N, -np.inf)
        effort = [np.zeros(N), np.zeros(N), np.zeros(N)]
        max_tau = [np.zeros(N), np.zeros(N), np.zeros(N)]
        sat_rows = np.zeros(N)
        diverged = np.zeros(N, dtype=bool)
        prev_tau, prev_t = None, None
        plant_rows = np.empty((N, n_rows, 6)) if record else None
        pos_rows = np.empty((N, n_rows)) if record else None
        last = None
        ri = 0
        with np.errstate(all="ignore"):
            for k in range(n_steps + 1):
                meas = (xp[0], xp[1], _wrap(xp[2]), xp[3], xp[4], xp[5])
                tau_cmd, xc_next, (pos_err, head_err) = self._ctrl_step(xc, meas, dt_c)
                tm = self.tm
                tau = [np.maximum(-tm[i], np.minimum(tm[i], tau_cmd[i])) for i in range(3)]
                if k % per == 0:
                    t = k * dt_c
                    sat = ((tau[0] != tau_cmd[0]) | (tau[1] != tau_cmd[1])
                           | (tau[2] != tau_cmd[2]))
                    bad = ~(pos_err < thr)
                    last_bad = np.where(bad, ri, last_bad)
                    if t >= t_end - WINDOW_S - 1e-9:
                        ss_win = ss_win + pos_err * pos_err
                        n_win += 1
                        max_win = np.maximum(max_win, pos_err)
                    for i in range(3):
                        at = np.abs(tau[i])
                        max_tau[i] = np.maximum(max_tau[i], at)
                        if prev_tau is not None:
                            effort[i] = effort[i] + 0.5 * (prev_tau[i] + at) * (t - prev_t)
                    prev_tau = [np.abs(a) for a in tau]
                    prev_t = t
                    sat_rows = sat_rows + sat
                    max_all = np.maximum(max_all, pos_err)
                    diverged |= ~np.isfinite(pos_err) | (pos_err > diverged_pos_err_m)
                    if record:
                        for i in range(6):
                            plant_rows[:, ri, i] = xp[i]
                        pos_rows[:, ri] = pos_err
                    last = (pos_err, head_err, [a.copy() for a in xc])
                    ri += 1
                if k == n_steps:
                    break
                for _ in range(self.n_sub):
                    xp = self._rk4(xp, tau, dt_p)
                xc = xc_next
        pos_err, head_err, xc_last = last
        t_arr = np.array(t_rows)
        conv_i = last_bad + 1
        t_conv = np.where(conv_i < n_rows, t_arr[np.minimum(conv_i, n_rows - 1)], np.nan)
        vcn, vce = xc_last[2], xc_last[3]
        met = {
            "duration_s": np.full(N, t_rows[-1] - t_rows[0]),
            "final_pos_err_m": pos_err,
            "final_heading_err_rad": head_err,
            "t_converge_s": t_conv,
            "rms_pos_err_last_100s_m": np.sqrt(ss_win / n_win),
            "max_pos_err_last_100s_m": max_win,
            "max_pos_err_m": max_all,
            "vc_hat_n_m_s": vcn,
            "vc_hat_e_m_s": vce,
            "vc_err_m_s": np.hypot(self.current[0] - vcn, self.current[1] - vce),
            "max_abs_tau_u_N": max_tau[0], "max_abs_tau_v_N": max_tau[1],
            "max_abs_tau_r_N_m": max_tau[2],
            "saturated_fraction": sat_rows / n_rows,
            "effort_u_N_s": effort[0], "effort_v_N_s": effort[1], "effort_r_N_m_s": effort[2],
        }
        for j, name in enumerate(self.unknown_names):
            true = self.phi_true[j]
            met[f"phi_hat_{name}"] = xc_last[4 + j]
            met[f"phi_rel_err_pct_{name}"] = np.where(
                true != 0.0, 100.0 * (true - xc_last[4 + j]) / np.where(true != 0, true, 1.0),
                np.nan)
        diverged |= ~np.isfinite(pos_err)
        met["diverged"] = diverged
        return BatchResult(met, self.unknown_names, t_arr, plant_rows, pos_rows)


def run_batch(scenarios: list[Scenario], duration_s: float | None = None, *,
              record: bool = False) -> BatchResult:
    """Run N scenarios of one structure in one vectorised sampled loop."""
    return Batch(scenarios, duration_s).run(record=record)
