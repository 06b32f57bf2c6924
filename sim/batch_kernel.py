"""The batch plant's RK4 sub-steps as one compiled loop (numba), optional.

:class:`sim.batch.Batch` spends most of a campaign in its plant: 5 RK4 steps per control
step, 4 derivative evaluations each, every one some 45 numpy operations on (N,) arrays
(docs/performance.md). :func:`plant_substeps` does the same arithmetic scenario by
scenario in one compiled loop, the numpy path's operations in its order
(:meth:`sim.batch.Batch._plant_f`, :meth:`~sim.batch.Batch._rk4`, which are
:mod:`sim.plant`'s), so no temporary array and no per-operation call remain; the
sines and cosines are the C library's, as numpy's on this platform
(``tests/test_batch_kernel.py`` compares the two paths bit for bit and fails on any
difference).

Used when numba is importable (``pip install vesselguide[fast]``) and the scenarios'
current is constant; ``VESSELGUIDE_BATCH_KERNEL=numpy`` turns it off. Without numba this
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
                if diag:
                    pu, pv = M[0, j] * su, M[4, j] * sv
                else:
                    pu = M[0, j] * su + M[1, j] * sv + M[2, j] * sr
                    pv = M[3, j] * su + M[4, j] * sv + M[5, j] * sr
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
                if diag:
                    a0, a1, a2 = Mi[0, j] * f0, Mi[4, j] * f1, Mi[8, j] * f2
                else:
                    a0 = Mi[0, j] * f0 + Mi[1, j] * f1 + Mi[2, j] * f2
                    a1 = Mi[3, j] * f0 + Mi[4, j] * f1 + Mi[5, j] * f2
                    a2 = Mi[6, j] * f0 + Mi[7, j] * f1 + Mi[8, j] * f2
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


def _compile():
    # no fastmath: IEEE operations as written (no reassociation, no fused multiply-add);
    # cached on disk beside this file (or numba's user cache), compiled in memory when no
    # cache folder can be written
    try:
        return numba.njit(cache=True, fastmath=False, error_model="numpy")(_plant_substeps)
    except RuntimeError:
        return numba.njit(cache=False, fastmath=False, error_model="numpy")(_plant_substeps)


plant_substeps = _compile() if AVAILABLE else None
