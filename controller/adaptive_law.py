"""The body of :class:`controller.adaptive.AdaptivePathFollower`'s law, compiled per law
structure (issue 24: the controller step).

The law (15), (21), (24a), (24b) with the anti-windup filter and the current observer is
written once, in :data:`LAW_SOURCE` below; what differs between laws is its *structure*:
which damping terms are known and which estimated (their rows and regressors), whether
C ν_r has Fossen's third row, whether there is a current observer. :func:`law_function`
writes the damping terms out for one structure (the loops over the terms, the list of
Φ_k φ_k + Φ_u φ̂ and the lists of rates and next estimates become straight-line code),
compiles that once per structure (cached) and returns the law bound to one law's
constants (closure variables, read as fast as locals). Nothing else is specialised: the
same operations on the same operands in the same order as the loops did (each row's sum
of damping terms starts at 0.0 and adds the known terms, then the estimated ones, in the
model's order), so the outputs are bit for bit those of the loops
(``tests/test_adaptive_law.py`` checks them against a loop form on every structure).

The generated source is made of this module's text and of integers only (row and
regressor indices, term counts): no number, name or text of a configuration enters it;
the constants are passed as values.
"""

from __future__ import annotations

import linecache
import math
from functools import lru_cache

from .model import REGRESSOR_SOURCE

# The law, as the body of `law(...)` inside a factory `make(k, known, unknown, ...)`.
# Lines `@KNOWN@`, `@UNKNOWN@` ... are replaced by the structure's code (see _render);
# `@OBS` lines are kept only with a current observer, `@NOOBS` lines only without one.
LAW_SOURCE = '''
def make(k, kcoef, unknown, path_evaluate, speed_evaluate, seat_observer, Evaluation,
         Diagnostics, ControllerState, _new):
    (M0, M1, M2, M3, M4, M5, M6, M7, M8, Mi0, Mi1, Mi2, Mi3, Mi4, Mi5, Mi6, Mi7, Mi8,
     K1a, K1b, K1c, K2a, K2b, K2c, lam, lam_beta, Sig_n, Sig_e, tm0, tm1, tm2,
     _known, _unknown, _fossen, gd_max, vc_max, obs_k) = k
    cos, sin, hypot, isfinite = math.cos, math.sin, math.hypot, math.isfinite
    _PI, _TWO_PI = math.pi, 2.0 * math.pi
    # the constants' negations, formed once (a negation is exact: the same numbers the
    # unary minus gave in each expression)
    nK1a, nK1b, nK1c, nlam = -K1a, -K1b, -K1c, -lam
    ntm0, ntm1, ntm2, ngd_max, nvc_max = -tm0, -tm1, -tm2, -gd_max, -vc_max
    @CONSTANTS@
    @OBS held, p_ss, inv_kappa = obs_k

    @BODIES@
    return law, step
'''

# The entries of the law: evaluate's (the flat state's parts; its Evaluation) and step's
# (a ControllerState; τ, the state dt later by the rectangle rule and the clamps,
# diagnostics). Both run BODY: `@EVAL` lines are evaluate's only, `@STEP` lines step's.
EVAL_ENTRY = """def law(gamma, gamma_dot, vcn, vce, phi, xi, chi, obs, meas, adapt, diagnostics):
"""
STEP_ENTRY = """def step(state, meas, dt, adapt=True):
    if not (dt >= 0.0 and isfinite(dt)):
        raise ValueError(f"dt must be finite and non-negative, got {dt!r}")
    @OBS state = seat_observer(state, meas)
    gamma, gamma_dot, (vcn, vce), phi, xi, chi, obs = state
"""
BODY = """xi_a, xi_b, xi_c = xi
chi_a, chi_b, chi_c = chi
xn, ye, psi = meas.eta
u, v, r = meas.nu_r
@PHI@

p = path_evaluate(gamma)
px, py, ppsi, x_g, y_g, psi_g, x_gg, y_gg, psi_gg = p
vd, vdg = speed_evaluate(gamma)
c, s = cos(psi), sin(psi)
ns = -s
e0, e1, e2 = xn - px, ye - py, (psi - ppsi + _PI) % _TWO_PI - _PI
z1a, z1b, z1c = c * e0 + s * e1, ns * e0 + c * e1, e2
zeta = gamma_dot - vd
w0, w1, w2 = vcn - x_g * vd, vce - y_g * vd, -psi_g * vd
wa, wb, wc = c * w0 + s * w1, ns * w0 + c * w1, w2
al_a, al_b, al_c = -wa - K1a * z1a, -wb - K1b * z1b, -wc - K1c * z1c
z2a, z2b, z2c = u - al_a, v - al_b, r - al_c
z1ba, z1bb, z1bc = z1a - xi_a, z1b - xi_b, z1c - xi_c
zba, zbb, zbc = z2a - chi_a, z2b - chi_b, z2c - chi_c
Mzb0 = M0 * zba + M1 * zbb + M2 * zbc
Mzb1 = M3 * zba + M4 * zbb + M5 * zbc
Mzb2 = M6 * zba + M7 * zbb + M8 * zbc
qa, qb = z1ba + K1a * Mzb0, z1bb + K1b * Mzb1
rho0, rho1 = c * qa - s * qb, s * qa + c * qb
@OBS pole = obs[4]
@OBS if held:
@OBS     L1 = L2 = L3 = 0.0
@OBS else:
@OBS     L1, L2, L3 = 3.0 * pole, 3.0 * pole * pole, pole * pole * pole
@OBS eo_n, eo_e = xn - obs[0], ye - obs[1]
if adapt:
    @NOOBS dvcn, dvce = Sig_n * rho0, Sig_e * rho1
    @OBS dvcn, dvce = obs[2] + L2 * eo_n, obs[3] + L2 * eo_e
    if (vcn >= vc_max and dvcn > 0.0) or (vcn <= nvc_max and dvcn < 0.0):
        dvcn = 0.0
    if (vce >= vc_max and dvce > 0.0) or (vce <= nvc_max and dvce < 0.0):
        dvce = 0.0
else:
    dvcn = dvce = 0.0
jvc_a, jvc_b = c * vcn + s * vce, ns * vcn + c * vce
jdv_a, jdv_b = c * dvcn + s * dvce, ns * dvcn + c * dvce
sig_a = nK1a * (u + r * z1b + jvc_a) - r * wb - jdv_a
sig_b = nK1b * (v - r * z1a + jvc_b) + r * wa - jdv_b
sig_c = nK1c * r
ja, jb = c * x_g + s * y_g, ns * x_g + c * y_g
h0 = x_gg * vd + x_g * vdg
h1 = y_gg * vd + y_g * vdg
h2 = psi_gg * vd + psi_g * vdg
ag_a = K1a * ja + c * h0 + s * h1
ag_b = K1b * jb - s * h0 + c * h1
ag_c = K1c * psi_g + h2
pu = M0 * u + M1 * v + M2 * r
pv = M3 * u + M4 * v + M5 * r
@CORIOLIS@
@TABLE@
D0 = D1 = D2 = 0.0
@OBS g_scale = p_ss / pole if pole > p_ss else 1.0
@KNOWN@
@UNKNOWN@
m0, m1, m2 = sig_a + ag_a * vd, sig_b + ag_b * vd, sig_c + ag_c * vd
t0 = -z1a - K2a * z2a - pv * r - D0 + M0 * m0 + M1 * m1 + M2 * m2
t1 = -z1b - K2b * z2b + pu * r - D1 + M3 * m0 + M4 * m1 + M5 * m2
t2 = -z1c - K2c * z2c + Cn2 - D2 + M6 * m0 + M7 * m1 + M8 * m2
y = t0 if t0 < tm0 else tm0
d0 = (y if y > ntm0 else ntm0) - t0
y = t1 if t1 < tm1 else tm1
d1 = (y if y > ntm1 else ntm1) - t1
y = t2 if t2 < tm2 else tm2
d2 = (y if y > ntm2 else ntm2) - t2
f0 = d0 - K2a * chi_a - xi_a
f1 = d1 - K2b * chi_b - xi_b
f2 = d2 - K2c * chi_c - xi_c
jx0, jx1 = c * xi_a - s * xi_b, s * xi_a + c * xi_b
mu = (-(x_g * (e0 - jx0) + y_g * (e1 - jx1) + psi_g * (e2 - xi_c))
      - (ag_a * Mzb0 + ag_b * Mzb1 + ag_c * Mzb2))
gamma_ddot = nlam * zeta - lam_beta * mu + vdg * gamma_dot
if (gamma_dot >= gd_max and gamma_ddot > 0.0) or (gamma_dot <= ngd_max
                                                  and gamma_ddot < 0.0):
    gamma_ddot = 0.0
rxa, rxb = r * xi_b - K1a * xi_a + chi_a, -r * xi_a - K1b * xi_b + chi_b
rxc = nK1c * xi_c + chi_c
rca = Mi0 * f0 + Mi1 * f1 + Mi2 * f2
rcb = Mi3 * f0 + Mi4 * f1 + Mi5 * f2
rcc = Mi6 * f0 + Mi7 * f1 + Mi8 * f2
@OBS or0 = c * u - s * v + vcn + L1 * eo_n
@OBS or1 = s * u + c * v + vce + L1 * eo_e
@OBS or2 = L3 * eo_n if adapt else 0.0
@OBS or3 = L3 * eo_e if adapt else 0.0
@OBS or4 = -pole * pole * inv_kappa if adapt and not held and pole > p_ss else 0.0
tau = (t0, t1, t2)
@EVAL if not diagnostics:
@EVAL     return _new(Evaluation, (tau, [gamma_dot, gamma_ddot, dvcn, dvce, @RATES@rxa,
@EVAL                                   rxb, rxc, rca, rcb, rcc@OBSRATES@], None))
diag = _new(Diagnostics, (
    (z1a, z1b, z1c), (z2a, z2b, z2c), zeta, mu, (al_a, al_b, al_c),
    (sig_a, sig_b, sig_c), (ag_a, ag_b, ag_c), hypot(e0, e1), e2, p, vd,
    d0 != 0.0 or d1 != 0.0 or d2 != 0.0, (z1ba, z1bb, z1bc), (zba, zbb, zbc)))
@EVAL return _new(Evaluation, (tau, (gamma_dot, gamma_ddot, dvcn, dvce, @RATES@rxa, rxb,
@EVAL                                rxc, rca, rcb, rcc@OBSRATES@), diag))
@STEP if dt == 0.0:
@STEP     return tau, state, diag
@STEP y = gamma_dot + dt * gamma_ddot
@STEP if not ngd_max <= y <= gd_max:
@STEP     y = min(gd_max, max(ngd_max, y))
@STEP vn = vcn + dt * dvcn
@STEP if not nvc_max <= vn <= vc_max:
@STEP     vn = min(vc_max, max(nvc_max, vn))
@STEP ve = vce + dt * dvce
@STEP if not nvc_max <= ve <= vc_max:
@STEP     ve = min(vc_max, max(nvc_max, ve))
@STEP @NEXT@
@OBS @STEP pn = obs[4] + dt * or4
@OBS @STEP if pn < p_ss:
@OBS @STEP     pn = p_ss
@STEP return tau, _new(ControllerState, (
@STEP     gamma + dt * gamma_dot, y, (vn, ve), @PHINEXT@,
@STEP     (xi_a + dt * rxa, xi_b + dt * rxb, xi_c + dt * rxc),
@STEP     (chi_a + dt * rca, chi_b + dt * rcb, chi_c + dt * rcc),
@STEP     @OBSNEXT@)), diag
"""


_ROW = "abc"  # z̄2's entries zba, zbb, zbc by row


def _tuple(items: list[str]) -> str:
    """Source of a tuple of ``items`` (``()`` and ``(x,)`` included)."""
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


def render(known: tuple[tuple[int, int], ...], unknown: tuple[tuple[int, int], ...],
           fossen: bool, observer: bool) -> str:
    """The factory's source for one structure: ``known`` the (row, regressor_table index)
    of each known term, ``unknown`` the (regressor_table index, row) of each estimated
    one, both in the model's order (what the loops of the law went through)."""
    n = len(unknown)
    used = sorted({i for _, i in known} | {i for i, _ in unknown})
    rep = {
        "@CONSTANTS@": [f"kc{j} = kcoef[{j}]" for j in range(len(known))]
        + [f"_, _, g{j}, lo{j}, hi{j} = unknown[{j}]" for j in range(n)],
        "@PHI@": [", ".join(f"ph{j}" for j in range(n)) + ("," if n == 1 else "") + " = phi"]
        if n else [],
        "@CORIOLIS@": ["Cn2 = pv * u - pu * v" if fossen else "Cn2 = 0.0"],
        # regressor_table(u, v, r)[i], only those used (model.REGRESSOR_SOURCE)
        "@TABLE@": [f"tab{i} = {REGRESSOR_SOURCE[i]}" for i in used],
        # each row's sum: D[row] += coef * tab[i] over the known terms, then
        # D[row] += tab[i] * φ̂_j over the estimated ones, in the model's order
        "@KNOWN@": [f"D{row} = D{row} + kc{j} * tab{i}" for j, (row, i) in enumerate(known)],
        "@UNKNOWN@": [line for j, (i, row) in enumerate(unknown) for line in (
            f"D{row} = D{row} + tab{i} * ph{j}",
            # with the observer's pole schedule Γ p_ss / p̂ (g{j} · 1.0 is g{j} exactly)
            f"rate{j} = g{j} * g_scale * tab{i} * zb{_ROW[row]} if adapt else 0.0"
            if observer else
            f"rate{j} = g{j} * tab{i} * zb{_ROW[row]} if adapt else 0.0",
            f"if (ph{j} >= hi{j} and rate{j} > 0.0) or (ph{j} <= lo{j} and rate{j} < 0.0):",
            f"    rate{j} = 0.0")],
        "@NEXT@": [line for j in range(n) for line in (
            f"q{j} = ph{j} + dt * rate{j}",
            f"if not lo{j} <= q{j} <= hi{j}:",
            f"    q{j} = min(hi{j}, max(lo{j}, q{j}))")],
    }
    inline = {
        "@RATES@": "".join(f"rate{j}, " for j in range(n)),
        "@OBSRATES@": ", or0, or1, or2, or3, or4" if observer else "",
        "@PHINEXT@": _tuple([f"q{j}" for j in range(n)]),
        "@OBSNEXT@": ("(obs[0] + dt * or0, obs[1] + dt * or1, obs[2] + dt * or2, "
                      "obs[3] + dt * or3, pn)" if observer else "()"),
    }
    keep = {"@OBS": observer, "@NOOBS": not observer}

    def lines(text: str, indent: str, entry: str) -> list[str]:
        out = []
        for line in text.splitlines():
            for tag, on in (*keep.items(), ("@EVAL", entry == "eval"),
                            ("@STEP", entry == "step")):
                stripped = line.lstrip()
                if stripped.startswith(tag + " "):
                    if not on:
                        break
                    line = line.replace(tag + " ", "", 1)
            else:
                stripped = line.strip()
                pad = indent + line[:len(line) - len(line.lstrip())]
                if stripped in rep:
                    out.extend(pad + x for x in rep[stripped])
                    continue
                for key, val in inline.items():
                    line = line.replace(key, val)
                out.append(indent + line if line.strip() else "")
        return out

    out = lines(LAW_SOURCE.split("    @BODIES@")[0], "", "")
    for entry, head in (("eval", EVAL_ENTRY), ("step", STEP_ENTRY)):
        out += lines(head, "    ", entry) + lines(BODY, "        ", entry) + [""]
    out += lines(LAW_SOURCE.split("    @BODIES@")[1], "", "")
    return "\n".join(out) + "\n"


@lru_cache(maxsize=64)
def _factory(known, unknown, fossen: bool, observer: bool):
    name = f"<adaptive law {known} {unknown}{' fossen' if fossen else ''}" \
           f"{' observer' if observer else ''}>"
    return compile_factory(render(known, unknown, fossen, observer), name)


def compile_factory(src: str, name: str = "<adaptive law>"):
    """The ``make`` of a factory's source (:func:`render`)."""
    # the source in linecache: a traceback through the law shows its lines
    linecache.cache[name] = (len(src), None, src.splitlines(True), name)
    ns = {"math": math}
    exec(compile(src, name, "exec"), ns)  # noqa: S102  our text and integers only
    return ns["make"]


def law_function(k, path_evaluate, speed_evaluate, seat_observer, Evaluation, Diagnostics,
                 ControllerState, new, make=None):
    """The law for the constants ``k`` (:class:`controller.adaptive.LawConstants`) with
    ``path_evaluate`` and ``speed_evaluate`` (the path's and the speed assignment's
    ``evaluate``): a function of (γ, γ̇, v̂_cn, v̂_ce, φ̂, ξ, χ, (η̂, b̂), measurement,
    adapt, diagnostics, dt, state) as ``AdaptivePathFollower._law`` documents.
    ``make``: another factory (:func:`compile_factory`), for tests."""
    make = make or _factory(tuple((row, i) for row, i, _ in k.known),
                            tuple((i, row) for i, row, *_ in k.unknown),
                            bool(k.fossen), k.obs is not None)
    return make(k, tuple(c for _, _, c in k.known), k.unknown, path_evaluate,
                speed_evaluate, seat_observer, Evaluation, Diagnostics, ControllerState, new)
