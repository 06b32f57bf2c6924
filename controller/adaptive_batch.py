"""The adaptive law of :mod:`controller.adaptive`, vectorised over N laws of one structure.

:class:`BatchAdaptiveLaw` holds N configured
:class:`~controller.adaptive.AdaptivePathFollower` laws as arrays (one element per law:
gains, mass matrix, coefficients, bounds, path and speed numbers may all differ) and
evaluates them at once: :meth:`~BatchAdaptiveLaw.evaluate` is
:meth:`AdaptivePathFollower.evaluate <controller.adaptive.AdaptivePathFollower.evaluate>`
— the control law (15) with σ (12) and αᵞ (13), the path-parameter law (21), the
adaptation laws (24a) and (24b), the anti-windup filter and the projections — on (N,)
arrays, and :meth:`~BatchAdaptiveLaw.step` is its sampled step (rectangle rule)
with the box clamps
(:meth:`~controller.adaptive.AdaptivePathFollower.step`), the current observer of
``current_observer_rad_s`` > 0 (its states η̂, b̂, p̂ ending the flat state, re-seated as
:meth:`~controller.adaptive.AdaptivePathFollower.seat_observer` does) included.
Each operation is the scalar code's operation, in the same order, on float64, so
element i equals the scalar law's result to round-off (``tests/test_batch.py``
compares whole closed loops, with saturation and active projection). The regressors are
:func:`controller.model.regressor_table`, the same function on arrays.

The laws of one batch share a *structure*: path and speed types, Coriolis model, which
damping terms exist and which are estimated, whether M is diagonal and whether v̂_c comes
from (24a) or the current observer. The flat state is
a list of (N,) arrays in the layout of
:meth:`ControllerState.as_tuple <controller.adaptive.ControllerState.as_tuple>`.
Pure maths: numpy, no clock, no I/O. :mod:`sim.batch` runs it against a vectorised plant;
:mod:`controller.registry` says which controllers have this form.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .adaptive import AdaptivePathFollower, ControllerState
from .model import CoriolisModel, regressor_table
from .paths_batch import BatchPath, BatchSpeed, column, wrap_angles


def diagonal(M) -> bool:
    """Whether the 3×3 matrix ``M`` (nested sequences) has zeros off its diagonal."""
    return all(M[i][j] == 0.0 for i in range(3) for j in range(3) if i != j)


def mat_vec(M, diag: bool, a, b, c):
    """M (a, b, c) with ``M`` the 9 entries row by row (numbers or (N,) arrays),
    skipping the zero entries of a diagonal M (``diag``)."""
    if diag:
        return M[0] * a, M[4] * b, M[8] * c
    return (M[0] * a + M[1] * b + M[2] * c, M[3] * a + M[4] * b + M[5] * c,
            M[6] * a + M[7] * b + M[8] * c)


def model_columns(models) -> tuple[list, list, list]:
    """The numbers of N :class:`controller.model.VesselModel` as (N,) columns: the mass
    matrix M and its inverse (9 entries each, row by row, as :func:`mat_vec` takes them)
    and tau_max [N, N, N·m] (3). The batch plant and the batch law both read them so."""
    M = [column([m.mass_matrix[i // 3][i % 3] for m in models]) for i in range(9)]
    Mi = [column([m.mass_matrix_inverse[i // 3][i % 3] for m in models]) for i in range(9)]
    tau_max = [column([m.tau_max[i] for m in models]) for i in range(3)]
    return M, Mi, tau_max


def law_structure(law: AdaptivePathFollower) -> tuple:
    """Laws with equal structures can share a :class:`BatchAdaptiveLaw`."""
    m = law.model
    return (type(law.path).__name__, type(law.speed).__name__, m.coriolis.value,
            diagonal(m.mass_matrix) and diagonal(m.mass_matrix_inverse),
            tuple((t.row, t.index, t.known) for t in m.damping), law.has_observer)


class BatchAdaptiveLaw:
    """N :class:`~controller.adaptive.AdaptivePathFollower` laws of one structure as
    arrays (see the module docstring).

    Parameters
    ----------
    laws:
        The N configured laws (non-empty, equal :func:`law_structure`).
    """

    def __init__(self, laws: Sequence[AdaptivePathFollower]):
        if not laws:
            raise ValueError("a batch needs at least one law")
        if any(type(law) is not AdaptivePathFollower for law in laws):
            raise ValueError("a batch law is made of AdaptivePathFollower laws")
        key = law_structure(laws[0])
        if any(law_structure(law) != key for law in laws[1:]):
            raise ValueError("laws of one batch must share a structure (law_structure)")
        m0 = laws[0].model
        self.n = len(laws)
        self.diag = key[3]
        self.fossen = m0.coriolis is CoriolisModel.FOSSEN
        # damping structure: (row, regressor_table index) of the known and unknown terms
        self.known_terms = [(t.row, t.index) for t in m0.known_terms]
        self.unknown_idx = list(m0.unknown_table_index)
        self.unknown_rows = list(m0.unknown_rows)
        self.n_u = len(self.unknown_idx)

        def per(f):
            return column([f(law) for law in laws])

        self.M, self.Mi, self.tm = model_columns([law.model for law in laws])
        self.coef_known = [per(lambda w, j=j: w.model.known_terms[j].coefficient)
                           for j in range(len(self.known_terms))]
        g = [law.gains for law in laws]
        self.K1 = [column([x.K1[i] for x in g]) for i in range(3)]
        self.K2 = [column([x.K2[i] for x in g]) for i in range(3)]
        self.lam = column([x.lam for x in g])
        self.lam_beta = column([x.lam * x.beta for x in g])
        self.Sigma1 = [column([x.Sigma1[i] for x in g]) for i in range(2)]
        self.Gamma = [column([x.Gamma[j] for x in g]) for j in range(self.n_u)]
        self.vc_max = per(lambda w: w.vc_hat_max_m_s)
        # |γ̇| bound of the projection; the clamps are skipped when no law has one
        self.gd_max = per(lambda w: w.gamma_dot_max)
        self.gd_bounded = bool(np.any(np.isfinite(self.gd_max)))
        self.lo = [per(lambda w, j=j: w.phi_hat_bounds[j][0]) for j in range(self.n_u)]
        self.hi = [per(lambda w, j=j: w.phi_hat_bounds[j][1]) for j in range(self.n_u)]
        # the current observer (AdaptivePathFollower: current_observer_rad_s > 0)
        self.observer = key[5]
        if self.observer:
            # its gains from the scheduled pole p̂ (the state's last number), zero when held
            self.obs_held = np.array([law._k.obs[0] for law in laws], dtype=bool)
            self.obs_p_ss = per(lambda w: w.current_observer_rad_s)
            self.obs_inv_kappa = per(lambda w: 1.0 / w.observer_decay)
            self.obs_reset = per(lambda w: w.observer_reset_m)
            self.obs_start = per(lambda w: w.observer_start)
        self.path = BatchPath([law.path for law in laws])
        self.speed = BatchSpeed([law.speed for law in laws])

    def flat_state(self, states: Sequence[ControllerState]) -> list[np.ndarray]:
        """N controller states as the flat layout of ControllerState.as_tuple, one (N,)
        array per number."""
        flat = [s.as_tuple() for s in states]
        return [column([x[i] for x in flat])
                for i in range(10 + self.n_u + (5 if self.observer else 0))]

    def prepare(self, meas):
        """What depends on the measurement only (cos ψ, sin ψ, the regressor table),
        shared by the evaluations of one step."""
        psi = meas[2]
        return np.cos(psi), np.sin(psi), regressor_table(meas[3], meas[4], meas[5])

    # ---- the continuous-time controller (AdaptivePathFollower.evaluate) ----------------
    def evaluate(self, x, meas, diagnostics: bool = True, pre=None):
        """τ (15), the state derivative ((21), (24a), (24b), anti-windup) and, with
        ``diagnostics``, (path error [m], heading error [rad]); else None.

        Parameters
        ----------
        x:
            The flat state, a list of (N,) arrays (:meth:`flat_state`).
        meas:
            (x north, y east, ψ, u_r, v_r, r), each an (N,) array.
        pre:
            :meth:`prepare` of ``meas`` (computed here when None).

        Returns
        -------
        (τ as three arrays, the state derivative as a list of arrays, diagnostics)
        """
        M, Mi, diag = self.M, self.Mi, self.diag
        K1a, K1b, K1c = self.K1
        K2a, K2b, K2c = self.K2
        n_u = self.n_u
        gamma, gamma_dot, vcn, vce = x[0], x[1], x[2], x[3]
        phi_hat = x[4:4 + n_u]
        xi_a, xi_b, xi_c, chi_a, chi_b, chi_c = x[4 + n_u:10 + n_u]
        xn, ye, psi, u, v, r = meas
        px, py, ppsi, x_g, y_g, psi_g, x_gg, y_gg, psi_gg = self.path.evaluate(gamma)
        vd, vdg = self.speed.evaluate(gamma)
        c, s, tab = self.prepare(meas) if pre is None else pre

        # Position/heading error in the inertial frame, heading wrapped (math page §3).
        e0, e1, e2 = xn - px, ye - py, wrap_angles(psi - ppsi)
        # z1 = Jᵀ (η − η_d)
        z1a, z1b, z1c = c * e0 + s * e1, -s * e0 + c * e1, e2
        # ζ = γ̇ − v_d(γ)
        zeta = gamma_dot - vd
        # w = Jᵀ (v̂_c − η_dᵞ v_d); α = −w − K1 z1
        w0, w1, w2 = vcn - x_g * vd, vce - y_g * vd, -psi_g * vd
        wa, wb, wc = c * w0 + s * w1, -s * w0 + c * w1, w2
        al_a, al_b, al_c = -wa - K1a * z1a, -wb - K1b * z1b, -wc - K1c * z1c
        # z2 = ν_r − α
        z2a, z2b, z2c = u - al_a, v - al_b, r - al_c
        # compensated errors z̄1 = z1 − ξ, z̄2 = z2 − χ (= z1, z2 unless τ saturated)
        z1ba, z1bb = z1a - xi_a, z1b - xi_b
        zba, zbb, zbc = z2a - chi_a, z2b - chi_b, z2c - chi_c
        Mzb0, Mzb1, Mzb2 = mat_vec(M, diag, zba, zbb, zbc)
        # ρ = J (z̄1 + K1 M z̄2)
        qa, qb = z1ba + K1a * Mzb0, z1bb + K1b * Mzb1
        rho0, rho1 = c * qa - s * qb, s * qa + c * qb
        # (24a) dv̂_c/dt = Σ ρ, projected onto the box |v̂_c,i| ≤ vc_hat_max; with the
        # current observer dv̂_c/dt = b̂ + L2 e, e = η − η̂
        if self.observer:
            k_o = 10 + n_u
            pole, held = x[k_o + 4], self.obs_held
            L1 = np.where(held, 0.0, 3.0 * pole)
            L2 = np.where(held, 0.0, 3.0 * pole * pole)
            L3 = np.where(held, 0.0, pole * pole * pole)
            eo_n, eo_e = xn - x[k_o], ye - x[k_o + 1]
            dvcn, dvce = x[k_o + 2] + L2 * eo_n, x[k_o + 3] + L2 * eo_e
        else:
            dvcn, dvce = self.Sigma1[0] * rho0, self.Sigma1[1] * rho1
        b = self.vc_max
        dvcn = np.where(((vcn >= b) & (dvcn > 0.0)) | ((vcn <= -b) & (dvcn < 0.0)), 0.0, dvcn)
        dvce = np.where(((vce >= b) & (dvce > 0.0)) | ((vce <= -b) & (dvce < 0.0)), 0.0, dvce)
        # σ (12) with (24a) substituted:
        #   σ = −K1 (ν_r − r S z1 + Jᵀ v̂_c) + r S Jᵀ (v̂_c − η_dᵞ v_d) − Jᵀ dv̂_c/dt
        jvc_a, jvc_b = c * vcn + s * vce, -s * vcn + c * vce
        jdv_a, jdv_b = c * dvcn + s * dvce, -s * dvcn + c * dvce
        sig_a = -K1a * (u + r * z1b + jvc_a) - r * wb - jdv_a
        sig_b = -K1b * (v - r * z1a + jvc_b) + r * wa - jdv_b
        sig_c = -K1c * r
        # αᵞ (13) = K1 Jᵀ η_dᵞ + Jᵀ (η_dᵞᵞ v_d + η_dᵞ v_dᵞ)
        ja, jb = c * x_g + s * y_g, -s * x_g + c * y_g
        h0 = x_gg * vd + x_g * vdg
        h1 = y_gg * vd + y_g * vdg
        h2 = psi_gg * vd + psi_g * vdg
        ag_a = K1a * ja + c * h0 + s * h1
        ag_b = K1b * jb - s * h0 + c * h1
        ag_c = K1c * psi_g + h2
        # Control law (15): τ = −z1 − K2 z2 + C ν_r − Φ_k φ_k − Φ_u φ̂ + M (σ + αᵞ v_d),
        # C ν_r with p = M ν_r: (−p_v r, p_u r, p_v u − p_u v), third row 0 for "paper"
        if diag:
            pu, pv = M[0] * u, M[4] * v
        else:
            pu = M[0] * u + M[1] * v + M[2] * r
            pv = M[3] * u + M[4] * v + M[5] * r
        Cn2 = pv * u - pu * v if self.fossen else 0.0
        D = [0.0, 0.0, 0.0]           # Φ_k φ_k + Φ_u φ̂
        for (row, i), coef in zip(self.known_terms, self.coef_known, strict=True):
            D[row] = D[row] + coef * tab[i]
        regs = [tab[i] for i in self.unknown_idx]
        rows = self.unknown_rows
        for j in range(n_u):
            D[rows[j]] = D[rows[j]] + regs[j] * phi_hat[j]
        m0, m1, m2 = sig_a + ag_a * vd, sig_b + ag_b * vd, sig_c + ag_c * vd
        if diag:
            t0 = -z1a - K2a * z2a - pv * r - D[0] + M[0] * m0
            t1 = -z1b - K2b * z2b + pu * r - D[1] + M[4] * m1
            t2 = -z1c - K2c * z2c + Cn2 - D[2] + M[8] * m2
        else:
            t0 = -z1a - K2a * z2a - pv * r - D[0] + M[0] * m0 + M[1] * m1 + M[2] * m2
            t1 = -z1b - K2b * z2b + pu * r - D[1] + M[3] * m0 + M[4] * m1 + M[5] * m2
            t2 = -z1c - K2c * z2c + Cn2 - D[2] + M[6] * m0 + M[7] * m1 + M[8] * m2
        # Anti-windup filter: ξ̇ = −r S ξ − K1 ξ + χ,  M χ̇ = −K2 χ − ξ + Δτ, Δτ = sat(τ) − τ
        tm = self.tm
        d0 = np.maximum(-tm[0], np.minimum(tm[0], t0)) - t0
        d1 = np.maximum(-tm[1], np.minimum(tm[1], t1)) - t1
        d2 = np.maximum(-tm[2], np.minimum(tm[2], t2)) - t2
        f0 = d0 - K2a * chi_a - xi_a
        f1 = d1 - K2b * chi_b - xi_b
        f2 = d2 - K2c * chi_c - xi_c
        # μ = −(η_dᵞ)ᵀ J z̄1 − (αᵞ)ᵀ M z̄2, with J z̄1 = (η − η_d, wrapped) − J ξ
        jx0, jx1 = c * xi_a - s * xi_b, s * xi_a + c * xi_b
        mu = (-(x_g * (e0 - jx0) + y_g * (e1 - jx1) + psi_g * (e2 - xi_c))
              - (ag_a * Mzb0 + ag_b * Mzb1 + ag_c * Mzb2))
        # (21): γ̈ = −λ ζ − λ β μ + v_dᵞ γ̇, projected onto |γ̇| ≤ γ̇_max
        gamma_ddot = -self.lam * zeta - self.lam_beta * mu + vdg * gamma_dot
        if self.gd_bounded:
            gm = self.gd_max
            gamma_ddot = np.where(((gamma_dot >= gm) & (gamma_ddot > 0.0))
                                  | ((gamma_dot <= -gm) & (gamma_ddot < 0.0)), 0.0, gamma_ddot)
        # (24b): dφ̂/dt = Γ π, π = Φ_uᵀ z̄2 (column j has one entry, in row rows[j]),
        # projected onto [low_j, high_j]
        zb = (zba, zbb, zbc)
        rates = [gamma_dot, gamma_ddot, dvcn, dvce]
        # with the observer's pole schedule: Γ p_ss / p̂ (AdaptivePathFollower._law)
        gam = self.Gamma
        if self.observer:
            g_scale = np.where(pole > self.obs_p_ss, self.obs_p_ss / pole, 1.0)
            gam = [g * g_scale for g in gam]
        for j in range(n_u):
            rate = gam[j] * regs[j] * zb[rows[j]]
            ph = phi_hat[j]
            rate = np.where(((ph >= self.hi[j]) & (rate > 0.0))
                            | ((ph <= self.lo[j]) & (rate < 0.0)), 0.0, rate)
            rates.append(rate)
        a0, a1, a2 = mat_vec(Mi, diag, f0, f1, f2)
        rates += (r * xi_b - K1a * xi_a + chi_a, -r * xi_a - K1b * xi_b + chi_b,
                  -K1c * xi_c + chi_c, a0, a1, a2)
        if self.observer:  # η̂̇ = J ν_r + v̂_c + L1 e, b̂̇ = L3 e, ṗ = −p̂²/κ down to p_ss
            rates += (c * u - s * v + vcn + L1 * eo_n, s * u + c * v + vce + L1 * eo_e,
                      L3 * eo_n, L3 * eo_e,
                      np.where(~held & (pole > self.obs_p_ss),
                               -pole * pole * self.obs_inv_kappa, 0.0))
        tau = (t0, t1, t2)
        if not diagnostics:
            return tau, rates, None
        return tau, rates, (np.hypot(e0, e1), e2)

    # ---- the sampled controller (AdaptivePathFollower.step) ----------------------------
    def step(self, x0, meas, dt: float):
        """τ for this sample, the state ``dt`` seconds later with ``meas`` held (the
        rectangle rule, then γ̇, v̂_c and φ̂ clamped into their boxes) and (path error, heading
        error) at this sample."""
        pre = self.prepare(meas)  # depends on the measurement only: shared by both
        if self.observer:  # AdaptivePathFollower.seat_observer
            k_o = 10 + self.n_u
            far = np.hypot(meas[0] - x0[k_o], meas[1] - x0[k_o + 1]) > self.obs_reset
            if np.any(far):
                x0 = list(x0)
                x0[k_o] = np.where(far, meas[0], x0[k_o])
                x0[k_o + 1] = np.where(far, meas[1], x0[k_o + 1])
                x0[k_o + 4] = np.where(far, self.obs_start, x0[k_o + 4])  # schedule again
        tau, f0, diag = self.evaluate(x0, meas, True, pre)
        xn = [a + dt * b for a, b in zip(x0, f0, strict=True)]  # the rectangle rule
        if self.gd_bounded:
            xn[1] = np.minimum(self.gd_max, np.maximum(-self.gd_max, xn[1]))
        b = self.vc_max
        xn[2] = np.minimum(b, np.maximum(-b, xn[2]))
        xn[3] = np.minimum(b, np.maximum(-b, xn[3]))
        for j in range(self.n_u):
            xn[4 + j] = np.minimum(self.hi[j], np.maximum(self.lo[j], xn[4 + j]))
        if self.observer:  # the scheduled pole stops at p_ss
            xn[-1] = np.maximum(self.obs_p_ss, xn[-1])
        return tau, xn, diag
