"""The batch plant's RK4 sub-steps and the batch law's step as compiled loops (numba),
optional.

:class:`sim.batch.Batch` spends most of a campaign in its plant: 5 RK4 steps per control
step, 4 derivative evaluations each, every one some 45 numpy operations on (N,) arrays
(docs/performance.md). :func:`plant_substeps` does the same arithmetic scenario by
scenario in one compiled loop, the numpy path's operations in its order
(:meth:`sim.batch.Batch._plant_f`, :meth:`~sim.batch.Batch._rk4`, which are
:mod:`sim.plant`'s), so no temporary array and no per-operation call remain; the
sines and cosines are the C library's, as numpy's on this platform
(``tests/test_batch_kernel.py`` compares the two paths bit for bit and fails on any
difference).

:func:`law_step` is :meth:`controller.adaptive_batch.BatchAdaptiveLaw.step` (and the
loop's clamp of τ) the same way: scenario by scenario, the numpy path's operations in
its order, bit for bit (``tests/test_batch_kernel.py``).

The plant kernel is used when numba is importable (``pip install vesselguide[fast]``) and
the scenarios' current is constant, the law kernel whenever numba is importable;
``VESSELGUIDE_BATCH_KERNEL=numpy`` turns both off. Without numba this
module imports, :data:`AVAILABLE` is False and nothing is compiled: the numpy path is
the reference and stays the default of an install without the extra.
"""

from __future__ import annotations

import math
import os

import numpy as np

try:  # the optional extra [fast]
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

AVAILABLE = numba is not None
ENV = "VESSELGUIDE_BATCH_KERNEL"


def enabled() -> bool:
    """numba importable and not turned off by ``VESSELGUIDE_BATCH_KERNEL=numpy``."""
    return AVAILABLE and os.environ.get(ENV, "").strip().lower() != "numpy"


def _mv3(A, j, diag, a, b, c):
    """Row-major 3×3 ``A[:, j]`` (9, N) times (a, b, c), each row's sum left to right as
    the numpy path writes it; only the diagonal when ``diag``. Inlined where used."""
    if diag:
        return A[0, j] * a, A[4, j] * b, A[8, j] * c
    return (A[0, j] * a + A[1, j] * b + A[2, j] * c,
            A[3, j] * a + A[4, j] * b + A[5, j] * c,
            A[6, j] * a + A[7, j] * b + A[8, j] * c)


def _plant_substeps(x, tau, M, Mi, diag, fossen, rows, idx, coef, vcn, vce, dt, n_sub):
    """``n_sub`` RK4 steps of (8a, 8b) with τ held, scenario by scenario, in place on
    ``x`` (6, N); the operations of sim.batch.Batch._plant_f and _rk4, in their order."""
    n = x.shape[1]
    nt = rows.shape[0]
    h = 0.5 * dt
    d6 = dt / 6.0
    k = np.empty((4, 6))
    tab = np.empty(8)
    for j in range(n):
        px, py, psi, u, v, r = x[0, j], x[1, j], x[2, j], x[3, j], x[4, j], x[5, j]
        t0, t1, t2 = tau[0, j], tau[1, j], tau[2, j]
        vc0, vc1 = vcn[j], vce[j]
        for _ in range(n_sub):
            sp, su, sv, sr = psi, u, v, r  # the stage's ψ, ν_r (x and y do not enter)
            for st in range(4):
                c, s = math.cos(sp), math.sin(sp)
                pu, pv, _ = _mv3(M, j, diag, su, sv, sr)
                cn0 = -pv * sr
                cn1 = pu * sr
                cn2 = pv * su - pu * sv if fossen else 0.0
                # regressor_table(u, v, r)
                au, av, ar = abs(su), abs(sv), abs(sr)
                tab[0], tab[1], tab[2], tab[3] = su, au * su, sv, av * sv
                tab[4], tab[5], tab[6], tab[7] = ar * sv, sr, ar * sr, sv * sv
                d0 = 0.0
                d1 = 0.0
                d2 = 0.0
                for q in range(nt):
                    term = coef[q, j] * tab[idx[q]]
                    if rows[q] == 0:
                        d0 = d0 + term
                    elif rows[q] == 1:
                        d1 = d1 + term
                    else:
                        d2 = d2 + term
                f0 = t0 - cn0 + d0
                f1 = t1 - cn1 + d1
                f2 = t2 - cn2 + d2
                a0, a1, a2 = _mv3(Mi, j, diag, f0, f1, f2)
                k[st, 0] = c * su - s * sv + vc0
                k[st, 1] = s * su + c * sv + vc1
                k[st, 2] = sr
                k[st, 3] = a0
                k[st, 4] = a1
                k[st, 5] = a2
                if st < 3:
                    w = h if st < 2 else dt
                    sp = psi + w * k[st, 2]
                    su = u + w * k[st, 3]
                    sv = v + w * k[st, 4]
                    sr = r + w * k[st, 5]
            px = px + d6 * (k[0, 0] + 2.0 * k[1, 0] + 2.0 * k[2, 0] + k[3, 0])
            py = py + d6 * (k[0, 1] + 2.0 * k[1, 1] + 2.0 * k[2, 1] + k[3, 1])
            psi = psi + d6 * (k[0, 2] + 2.0 * k[1, 2] + 2.0 * k[2, 2] + k[3, 2])
            u = u + d6 * (k[0, 3] + 2.0 * k[1, 3] + 2.0 * k[2, 3] + k[3, 3])
            v = v + d6 * (k[0, 4] + 2.0 * k[1, 4] + 2.0 * k[2, 4] + k[3, 4])
            r = r + d6 * (k[0, 5] + 2.0 * k[1, 5] + 2.0 * k[2, 5] + k[3, 5])
        x[0, j], x[1, j], x[2, j], x[3, j], x[4, j], x[5, j] = px, py, psi, u, v, r


def _jit(f, inline=False):
    # no fastmath: IEEE operations as written (no reassociation, no fused multiply-add);
    # cached on disk beside this file (or numba's user cache), compiled in memory when no
    # cache folder can be written
    opts = {"inline": "always"} if inline else {}
    try:
        return numba.njit(cache=True, fastmath=False, error_model="numpy", **opts)(f)
    except RuntimeError:
        return numba.njit(cache=False, fastmath=False, error_model="numpy", **opts)(f)



if AVAILABLE:
    _mv3 = _jit(_mv3, inline=True)
plant_substeps = _jit(_plant_substeps) if AVAILABLE else None


# ---- the batch law (controller.adaptive_batch.BatchAdaptiveLaw.step), compiled ----------
#
# Path kinds and speed kinds as the kernel numbers them (law_args).
PATH_BERNOULLI, PATH_GERONO, PATH_CIRCLE, PATH_LINE = 0, 1, 2, 3
SPEED_CONSTANT, SPEED_SINUSOID = 0, 1


def _np_max(a, b):
    """np.maximum(a, b) of two floats: a when a is NaN, a when a > b, else b (so b, the
    second, when they are equal: np.maximum(-0.0, 0.0) is 0.0 and (0.0, -0.0) is -0.0,
    as numpy's loops give on this platform; tests/test_batch_kernel.py checks)."""
    if a != a or a > b:
        return a
    return b


def _np_min(a, b):
    """np.minimum(a, b) of two floats, the mirror of _np_max."""
    if a != a or a < b:
        return a
    return b


def _law_step(x, xp, dt, tm, M, Mi, diag, fossen, K1, K2, lam, lam_beta, Sigma1, Gamma,
              vc_max, gd_max, gd_bounded, lo, hi, known_rows, known_idx, coef_known,
              unknown_idx, unknown_rows, observer, obs, path_kind, pp, off, has_off,
              speed_kind, sp):
    """BatchAdaptiveLaw.step on the flat state ``x`` (nx, N) at the plant state ``xp``
    (6, N; ψ wrapped here as sim.batch.Batch.run wraps it), scenario by scenario, the
    numpy path's operations in its order; also τ clamped to ±tau_max as the loop clamps
    it. Returns (τ commanded (3, N), τ clamped (3, N), the next state (nx, N), path error
    (N,), heading error (N,))."""
    nx, n = x.shape
    n_u = unknown_idx.shape[0]
    nk = known_idx.shape[0]
    pi = math.pi
    two_pi = 2.0 * math.pi
    tau_cmd = np.empty((3, n))
    tau_out = np.empty((3, n))
    xn = np.empty((nx, n))
    pos = np.empty(n)
    head = np.empty(n)
    x0 = np.empty(nx)
    rates = np.empty(nx)
    tab = np.empty(8)
    zb = np.empty(3)
    D = np.empty(3)
    regs = np.empty(max(n_u, 1))
    k_o = 10 + n_u
    for j in range(n):
        for i in range(nx):
            x0[i] = x[i, j]
        mx, my = xp[0, j], xp[1, j]
        psi = (xp[2, j] + pi) % two_pi - pi  # wrap_angles
        u, v, r = xp[3, j], xp[4, j], xp[5, j]
        # prepare(): cos ψ, sin ψ, regressor_table(u, v, r)
        c, s = math.cos(psi), math.sin(psi)
        au, av, ar = abs(u), abs(v), abs(r)
        tab[0], tab[1], tab[2], tab[3] = u, au * u, v, av * v
        tab[4], tab[5], tab[6], tab[7] = ar * v, r, ar * r, v * v
        if observer:  # seat_observer
            if math.hypot(mx - x0[k_o], my - x0[k_o + 1]) > obs[2, j]:
                x0[k_o] = mx
                x0[k_o + 1] = my
                x0[k_o + 4] = obs[3, j]
        gamma, gamma_dot, vcn, vce = x0[0], x0[1], x0[2], x0[3]
        xi_a, xi_b, xi_c = x0[4 + n_u], x0[5 + n_u], x0[6 + n_u]
        chi_a, chi_b, chi_c = x0[7 + n_u], x0[8 + n_u], x0[9 + n_u]
        # the path point (controller.paths_batch.BatchPath.evaluate)
        g = gamma
        if path_kind == PATH_BERNOULLI:
            a = pp[0, j]
            th = g / a
            ps, pc = math.sin(th), math.cos(th)
            s2, c2 = 2.0 * ps * pc, pc * pc - ps * ps
            Dq = 1.0 + ps * ps
            D1, D2, D3 = s2, 2.0 * c2, -4.0 * s2
            q0 = a * pc / Dq
            q1 = (-a * ps - q0 * D1) / Dq
            q2 = (-a * pc - 2.0 * q1 * D1 - q0 * D2) / Dq
            q3 = (a * ps - 3.0 * q2 * D1 - 3.0 * q1 * D2 - q0 * D3) / Dq
            w0 = 0.5 * a * s2 / Dq
            w1 = (a * c2 - w0 * D1) / Dq
            w2 = (-2.0 * a * s2 - 2.0 * w1 * D1 - w0 * D2) / Dq
            w3 = (-4.0 * a * c2 - 3.0 * w2 * D1 - 3.0 * w1 * D2 - w0 * D3) / Dq
            k1, k2, k3 = pp[3, j], pp[4, j], pp[5, j]
            px, py = q0 + pp[1, j], w0 + pp[2, j]
            x1, y1, x2, y2, x3, y3 = q1 * k1, w1 * k1, q2 * k2, w2 * k2, q3 * k3, w3 * k3
        elif path_kind == PATH_GERONO:
            a = pp[0, j]
            th = g / a
            ps, pc = math.sin(th), math.cos(th)
            s2, c2 = 2.0 * ps * pc, pc * pc - ps * ps
            aa = a * a
            px, py = a * pc + pp[1, j], 0.5 * a * s2 + pp[2, j]
            x1, y1, x2, y2 = -ps, c2, -pc / a, -2.0 * s2 / a
            x3, y3 = ps / aa, -4.0 * c2 / aa
        elif path_kind == PATH_CIRCLE:
            R, d = pp[0, j], pp[3, j]
            th = g / R
            ps, pc = math.sin(th), math.cos(th)
            RR = R * R
            px, py = pp[1, j] + R * pc, pp[2, j] + d * R * ps
            x1, y1, x2, y2 = -ps, d * pc, -pc / R, -d * ps / R
            x3, y3 = ps / RR, -d * pc / RR
        else:  # a line
            z = 0.0
            lc, ls = pp[0, j], pp[1, j]
            px, py = pp[2, j] + g * lc, pp[3, j] + g * ls
            x1, y1, x2, y2, x3, y3 = lc + z, ls + z, z, z, z, z
        # _heading_point
        offset = off[j]
        qq = x1 * x1 + y1 * y1
        ppsi = math.atan2(y1, x1) + offset
        if has_off and offset != 0.0:
            ppsi = math.atan2(math.sin(ppsi), math.cos(ppsi))
        nn = x1 * y2 - y1 * x2
        psi_g = nn / qq
        dq = 2.0 * (x1 * x2 + y1 * y2)
        psi_gg = (x1 * y3 - y1 * x3) / qq - psi_g * dq / qq
        x_g, y_g, x_gg, y_gg = x1, y1, x2, y2
        # the speed assignment (BatchSpeed.evaluate)
        if speed_kind == SPEED_CONSTANT:
            vd, vdg = sp[0, j], 0.0
        else:
            kg = sp[2, j] * g
            vd, vdg = sp[0, j] + sp[1, j] * math.sin(kg), sp[3, j] * math.cos(kg)
        K1a, K1b, K1c = K1[0, j], K1[1, j], K1[2, j]
        K2a, K2b, K2c = K2[0, j], K2[1, j], K2[2, j]
        # evaluate(): the numpy path's lines, in its order
        e0, e1, e2 = mx - px, my - py, (psi - ppsi + pi) % two_pi - pi
        z1a, z1b, z1c = c * e0 + s * e1, -s * e0 + c * e1, e2
        zeta = gamma_dot - vd
        w0, w1, w2 = vcn - x_g * vd, vce - y_g * vd, -psi_g * vd
        wa, wb, wc = c * w0 + s * w1, -s * w0 + c * w1, w2
        al_a, al_b, al_c = -wa - K1a * z1a, -wb - K1b * z1b, -wc - K1c * z1c
        z2a, z2b, z2c = u - al_a, v - al_b, r - al_c
        z1ba, z1bb = z1a - xi_a, z1b - xi_b
        zba, zbb, zbc = z2a - chi_a, z2b - chi_b, z2c - chi_c
        Mzb0, Mzb1, Mzb2 = _mv3(M, j, diag, zba, zbb, zbc)
        qa, qb = z1ba + K1a * Mzb0, z1bb + K1b * Mzb1
        rho0, rho1 = c * qa - s * qb, s * qa + c * qb
        pole = 0.0
        held = False
        L1 = L2 = L3 = 0.0
        eo_n = eo_e = 0.0
        if observer:
            pole, held = x0[k_o + 4], obs[0, j] != 0.0
            L1 = 0.0 if held else 3.0 * pole
            L2 = 0.0 if held else 3.0 * pole * pole
            L3 = 0.0 if held else pole * pole * pole
            eo_n, eo_e = mx - x0[k_o], my - x0[k_o + 1]
            dvcn, dvce = x0[k_o + 2] + L2 * eo_n, x0[k_o + 3] + L2 * eo_e
        else:
            dvcn, dvce = Sigma1[0, j] * rho0, Sigma1[1, j] * rho1
        b = vc_max[j]
        if (vcn >= b and dvcn > 0.0) or (vcn <= -b and dvcn < 0.0):
            dvcn = 0.0
        if (vce >= b and dvce > 0.0) or (vce <= -b and dvce < 0.0):
            dvce = 0.0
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
        pu, pv, _ = _mv3(M, j, diag, u, v, r)
        Cn2 = pv * u - pu * v if fossen else 0.0
        D[0] = 0.0
        D[1] = 0.0
        D[2] = 0.0
        for q in range(nk):
            D[known_rows[q]] = D[known_rows[q]] + coef_known[q, j] * tab[known_idx[q]]
        for q in range(n_u):
            regs[q] = tab[unknown_idx[q]]
            D[unknown_rows[q]] = D[unknown_rows[q]] + regs[q] * x0[4 + q]
        m0, m1, m2 = sig_a + ag_a * vd, sig_b + ag_b * vd, sig_c + ag_c * vd
        if diag:
            t0 = -z1a - K2a * z2a - pv * r - D[0] + M[0, j] * m0
            t1 = -z1b - K2b * z2b + pu * r - D[1] + M[4, j] * m1
            t2 = -z1c - K2c * z2c + Cn2 - D[2] + M[8, j] * m2
        else:
            t0 = (-z1a - K2a * z2a - pv * r - D[0] + M[0, j] * m0 + M[1, j] * m1
                  + M[2, j] * m2)
            t1 = (-z1b - K2b * z2b + pu * r - D[1] + M[3, j] * m0 + M[4, j] * m1
                  + M[5, j] * m2)
            t2 = (-z1c - K2c * z2c + Cn2 - D[2] + M[6, j] * m0 + M[7, j] * m1
                  + M[8, j] * m2)
        tm0, tm1, tm2 = tm[0, j], tm[1, j], tm[2, j]
        d0 = _np_max(-tm0, _np_min(tm0, t0)) - t0
        d1 = _np_max(-tm1, _np_min(tm1, t1)) - t1
        d2 = _np_max(-tm2, _np_min(tm2, t2)) - t2
        f0 = d0 - K2a * chi_a - xi_a
        f1 = d1 - K2b * chi_b - xi_b
        f2 = d2 - K2c * chi_c - xi_c
        jx0, jx1 = c * xi_a - s * xi_b, s * xi_a + c * xi_b
        mu = (-(x_g * (e0 - jx0) + y_g * (e1 - jx1) + psi_g * (e2 - xi_c))
              - (ag_a * Mzb0 + ag_b * Mzb1 + ag_c * Mzb2))
        gamma_ddot = -lam[j] * zeta - lam_beta[j] * mu + vdg * gamma_dot
        if gd_bounded:
            gm = gd_max[j]
            if (gamma_dot >= gm and gamma_ddot > 0.0) or (gamma_dot <= -gm
                                                            and gamma_ddot < 0.0):
                gamma_ddot = 0.0
        zb[0], zb[1], zb[2] = zba, zbb, zbc
        rates[0], rates[1], rates[2], rates[3] = gamma_dot, gamma_ddot, dvcn, dvce
        g_scale = 1.0
        if observer:
            p_ss = obs[1, j]
            g_scale = p_ss / pole if pole > p_ss else 1.0
        for q in range(n_u):
            gq = Gamma[q, j] * g_scale if observer else Gamma[q, j]
            rate = gq * regs[q] * zb[unknown_rows[q]]
            ph = x0[4 + q]
            if (ph >= hi[q, j] and rate > 0.0) or (ph <= lo[q, j] and rate < 0.0):
                rate = 0.0
            rates[4 + q] = rate
        a0, a1, a2 = _mv3(Mi, j, diag, f0, f1, f2)
        rates[4 + n_u] = r * xi_b - K1a * xi_a + chi_a
        rates[5 + n_u] = -r * xi_a - K1b * xi_b + chi_b
        rates[6 + n_u] = -K1c * xi_c + chi_c
        rates[7 + n_u], rates[8 + n_u], rates[9 + n_u] = a0, a1, a2
        if observer:
            rates[k_o] = c * u - s * v + vcn + L1 * eo_n
            rates[k_o + 1] = s * u + c * v + vce + L1 * eo_e
            rates[k_o + 2] = L3 * eo_n
            rates[k_o + 3] = L3 * eo_e
            rates[k_o + 4] = (-pole * pole * obs[4, j]
                              if (not held) and pole > obs[1, j] else 0.0)
        # step(): the rectangle rule, then the clamps
        for i in range(nx):
            xn[i, j] = x0[i] + dt * rates[i]
        if gd_bounded:
            gm = gd_max[j]
            xn[1, j] = _np_min(gm, _np_max(-gm, xn[1, j]))
        xn[2, j] = _np_min(b, _np_max(-b, xn[2, j]))
        xn[3, j] = _np_min(b, _np_max(-b, xn[3, j]))
        for q in range(n_u):
            xn[4 + q, j] = _np_min(hi[q, j], _np_max(lo[q, j], xn[4 + q, j]))
        if observer:
            xn[nx - 1, j] = _np_max(obs[1, j], xn[nx - 1, j])
        tau_cmd[0, j], tau_cmd[1, j], tau_cmd[2, j] = t0, t1, t2
        # sim.batch.Batch.run: τ clamped to ±tau_max
        tau_out[0, j] = _np_max(-tm0, _np_min(tm0, t0))
        tau_out[1, j] = _np_max(-tm1, _np_min(tm1, t1))
        tau_out[2, j] = _np_max(-tm2, _np_min(tm2, t2))
        pos[j] = math.hypot(e0, e1)
        head[j] = e2
    return tau_cmd, tau_out, xn, pos, head


def law_args(law) -> tuple:
    """The numbers of a :class:`controller.adaptive_batch.BatchAdaptiveLaw` as
    :func:`law_step` takes them after (x, xp, dt): C arrays of shape (k, N)."""
    from controller.paths import Circle, ConstantSpeed, LemniscateBernoulli, LemniscateGerono

    n = law.n

    def rows(cols, k=None):
        k = len(cols) if k is None else k
        if not k:
            return np.zeros((0, n))
        return np.ascontiguousarray(np.broadcast_to(np.array(cols, dtype=float), (k, n)))

    def ints(v):
        return np.array(v, dtype=np.int64)

    p = law.path
    if p.kind is LemniscateBernoulli:
        kind, pp = PATH_BERNOULLI, [p.a, p.cn, p.ce, p.k1, p.k2, p.k3]
    elif p.kind is LemniscateGerono:
        kind, pp = PATH_GERONO, [p.a, p.cn, p.ce]
    elif p.kind is Circle:
        kind, pp = PATH_CIRCLE, [p.R, p.cn, p.ce, p.d]
    else:
        kind, pp = PATH_LINE, [p.c, p.s, p.n0, p.e0]
    sp = law.speed
    if sp.kind is ConstantSpeed:
        skind, sv = SPEED_CONSTANT, [sp.v0]
    else:
        skind, sv = SPEED_SINUSOID, [sp.v0, sp.A, sp.k, sp.Ak]
    if law.observer:
        obs = rows([law.obs_held.astype(float), law.obs_p_ss, law.obs_reset, law.obs_start,
                    law.obs_inv_kappa])
    else:
        obs = np.zeros((5, n))
    return (rows(law.tm), rows(law.M), rows(law.Mi), law.diag, law.fossen, rows(law.K1),
            rows(law.K2), rows([law.lam])[0].copy(), rows([law.lam_beta])[0].copy(),
            rows(law.Sigma1), rows(law.Gamma, law.n_u), rows([law.vc_max])[0].copy(),
            rows([law.gd_max])[0].copy(), law.gd_bounded, rows(law.lo, law.n_u),
            rows(law.hi, law.n_u), ints([row for row, _ in law.known_terms]),
            ints([i for _, i in law.known_terms]), rows(law.coef_known),
            ints(law.unknown_idx), ints(law.unknown_rows), law.observer, obs, kind, rows(pp),
            rows([law.path.off])[0].copy(), law.path.has_off, skind, rows(sv))


if AVAILABLE:
    _np_max = _jit(_np_max)
    _np_min = _jit(_np_min)
    law_step = _jit(_law_step)
else:  # pragma: no cover - exercised where numba is absent
    law_step = None
