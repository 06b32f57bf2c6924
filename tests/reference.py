"""An independent matrix-form implementation of the controller, straight from the math page.

Written with numpy matrices (J, S, M, Φ as arrays) and no shared code with
``controller.adaptive`` beyond the path/model objects, so that comparing the two
catches transcription slips in the optimised scalar code.
"""

from __future__ import annotations

import numpy as np

S = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def J(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def coriolis_matrix(model, nu):
    """C(ν_r) as a matrix (Sec. 5 for 'paper'; Fossen's 3-DOF form for 'fossen')."""
    M = np.asarray(model.mass_matrix)
    p = M @ nu
    C = np.array([[0.0, 0.0, -p[1]], [0.0, 0.0, p[0]], [p[1], -p[0], 0.0]])
    if model.coriolis.value == "paper":
        C[2, :] = 0.0
    return C


def reference(ctrl, x, eta, nu, *, vc_true=None, phi_u_true=None):
    """Everything of math page §4 as a dict of numpy arrays.

    With ``vc_true``/``phi_u_true`` the control law is the non-adaptive backstepping law
    given the truth (v̂_c = v_c, φ̂ = φ_u), whatever x holds.
    """
    model, g = ctrl.model, ctrl.gains
    x = np.asarray(x, dtype=float)
    gamma, gamma_dot = x[0], x[1]
    vc_hat = np.array([x[2], x[3], 0.0]) if vc_true is None else np.array([*vc_true, 0.0])
    n_u = len(model.unknown_terms)
    phi_hat = x[4:4 + n_u] if phi_u_true is None else np.asarray(phi_u_true, dtype=float)
    xi = x[4 + n_u:7 + n_u]
    chi = x[7 + n_u:10 + n_u]
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    K1, K2 = np.diag(g.K1), np.diag(g.K2)
    Sigma = np.diag([g.Sigma1[0], g.Sigma1[1], 0.0])
    Gamma = np.diag(g.Gamma) if len(g.Gamma) else np.zeros((0, 0))
    M = np.asarray(model.mass_matrix)

    p = ctrl.path.evaluate(gamma)
    eta_d = np.array([p.x, p.y, p.psi])
    eta_dg = np.array([p.x_g, p.y_g, p.psi_g])
    eta_dgg = np.array([p.x_gg, p.y_gg, p.psi_gg])
    vd, vdg = ctrl.speed.evaluate(gamma)

    Jm = J(eta[2])
    e = eta - eta_d
    e[2] = wrap(e[2])
    z1 = Jm.T @ e
    zeta = gamma_dot - vd
    alpha = -Jm.T @ (vc_hat - eta_dg * vd) - K1 @ z1
    z2 = nu - alpha
    z1b, zb = z1 - xi, z2 - chi  # the anti-windup's compensated errors
    rho = Jm @ (z1b + K1 @ M @ zb)
    dvc = Sigma @ rho if vc_true is None else np.zeros(3)
    r = nu[2]
    sigma = (-K1 @ (nu - r * S @ z1 + Jm.T @ vc_hat)
             + r * S @ Jm.T @ (vc_hat - eta_dg * vd) - Jm.T @ dvc)           # (12)
    alpha_g = K1 @ Jm.T @ eta_dg + Jm.T @ (eta_dgg * vd + eta_dg * vdg)     # (13)
    Phi_k = model.regressor_matrix(*nu, known=True)
    Phi_u = model.regressor_matrix(*nu, known=False)
    phi_k = np.array([t.coefficient for t in model.known_terms])
    C = coriolis_matrix(model, nu)
    tau = (-z1 - K2 @ z2 + C @ nu - Phi_k @ phi_k - Phi_u @ phi_hat
           + M @ (sigma + alpha_g * vd))                                      # (15)
    mu = -eta_dg @ Jm @ z1b - alpha_g @ M @ zb
    gamma_ddot = -g.lam * zeta - g.lam * g.beta * mu + vdg * gamma_dot       # (21)
    dphi = Gamma @ (Phi_u.T @ zb) if vc_true is None else np.zeros(len(phi_hat))  # (24b)
    tau_max = np.asarray(model.tau_max)
    dtau = np.clip(tau, -tau_max, tau_max) - tau
    dxi = -r * S @ xi - K1 @ xi + chi
    dchi = np.linalg.solve(M, -K2 @ chi - xi + dtau)
    return dict(tau=tau, z1=z1, z2=z2, zeta=zeta, alpha=alpha, sigma=sigma,
                alpha_gamma=alpha_g, mu=mu, rho=rho, gamma_ddot=gamma_ddot,
                dvc=dvc[:2], dphi=dphi, dxi=dxi, dchi=dchi)


def plant_rhs(model, current, xp, tau):
    """(8a), (8b) in matrix form."""
    xp = np.asarray(xp, dtype=float)
    eta, nu = xp[:3], xp[3:]
    M = np.asarray(model.mass_matrix)
    Phi = model.regressor_matrix(*nu)
    phi = np.array([t.coefficient for t in model.damping])
    C = coriolis_matrix(model, nu)
    deta = J(eta[2]) @ nu + np.array([current[0], current[1], 0.0])
    dnu = np.linalg.solve(M, np.asarray(tau) - C @ nu + Phi @ phi)
    return np.concatenate([deta, dnu])
