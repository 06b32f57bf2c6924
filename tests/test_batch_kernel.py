"""sim.batch_kernel (numba, the optional extra [fast]) against the numpy path of sim.batch:
the same plant trajectories and metrics, bit for bit. Skipped without numba."""

import dataclasses
import math
import re
import zlib

import numpy as np
import pytest
from conftest import ROOT

from sim import batch_kernel
from sim.batch import Batch
from sim.config import load, loads

CONFIGS = ROOT / "configs"

pytestmark = pytest.mark.skipif(not batch_kernel.AVAILABLE,
                                reason="numba not installed (pip install vesselguide[fast])")


def _coupled() -> str:
    """configs/paper.toml with Fossen's C and a full (coupled) M: the kernel's other
    branches."""
    text = (CONFIGS / "paper.toml").read_text(encoding="utf-8")
    for line in ("m_u_kg = 421.8", "m_v_kg = 1008.1", "I_r_kg_m2 = 690.5"):
        assert line in text
        text = text.replace(line, "")
    text = text.replace('coriolis = "paper"', 'coriolis = "fossen"\nmass_matrix_si = '
                        '[[421.8, 0.0, 0.0], [0.0, 1008.1, 40.0], [0.0, 40.0, 690.5]]')
    return text


def _scenarios(name: str, n: int):
    if name == "coupled":
        sc = loads(_coupled(), source="paper.toml, coupled").scenario
    else:
        sc = load(CONFIGS / name).scenario
    out = []
    for i in range(n):  # currents and starts that differ, some saturating
        cur = (1.6 * np.cos(0.7 * i), 1.6 * np.sin(0.7 * i))
        init = tuple(v + 0.5 * i if j < 2 else v for j, v in enumerate(sc.initial_plant_state))
        out.append(dataclasses.replace(sc, current_ned=cur, initial_plant_state=init))
    return out


def _run(scs, mode, monkeypatch):
    monkeypatch.setenv(batch_kernel.ENV, mode)
    b = Batch(scs, 20.0)
    assert b.use_kernel() is (mode != "numpy")
    return b.run(record=True)


@pytest.mark.parametrize("name", ["paper.toml", "coupled", "ardusub-builtin.toml"])
def test_kernel_equals_the_numpy_path_bit_for_bit(name, monkeypatch):
    scs = _scenarios(name, 7)
    assert Batch(scs, 1.0).diag is (name != "coupled")
    ref = _run(scs, "numpy", monkeypatch)
    got = _run(scs, "numba", monkeypatch)
    assert np.array_equal(ref.plant_rows, got.plant_rows, equal_nan=True)
    assert ref.metrics.keys() == got.metrics.keys()
    for k in ref.metrics:
        assert np.array_equal(ref.metrics[k], got.metrics[k], equal_nan=True), k


def test_kernel_is_off_with_the_environment_switch(monkeypatch):
    monkeypatch.setenv(batch_kernel.ENV, "numpy")
    assert not batch_kernel.enabled()
    monkeypatch.setenv(batch_kernel.ENV, "")
    assert batch_kernel.enabled()


# ---- the compiled batch law (sim.batch_kernel.law_step) ---------------------------------

PAPER_TEXT = (CONFIGS / "paper.toml").read_text(encoding="utf-8")
PATH_BLOCK = 'type = "lemniscate_bernoulli" # or lemniscate_gerono, circle, line\na_m = 40.0\n'


def _with_path(block: str, text: str = PAPER_TEXT) -> str:
    assert PATH_BLOCK in text
    return text.replace(PATH_BLOCK, block)


def _constant_speed(text: str) -> str:
    old = 'amplitude_m_s = -0.2\nk_rad_per_m = 0.05            # 2 / a\n'
    assert old in text and 'type = "sinusoid"\n' in text
    return text.replace(old, "").replace('type = "sinusoid"\n', 'type = "constant"\n')


def _same(a, b) -> bool:
    """Equal bit for bit (so +0.0 is not -0.0), any NaN equal to any NaN."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return False
    ok = ~np.isnan(a)
    return np.array_equal(a[ok].view(np.int64), b[ok].view(np.int64))


def _all_known(text: str = PAPER_TEXT) -> str:
    """Every damping term known: no φ̂, no Γ (n_u = 0)."""
    text = text.replace("known = false", "known = true")
    for table in (r"\[controller\.Gamma\]", r"\[initial\.estimates\.phi_hat\]"):
        text, k = re.subn(table + r"[^\[]*", "", text)
        assert k == 1
    return text


#: structures of the batch law: paths, speeds, Coriolis and M, the observer, the
#: projections (TOML text, extra overrides)
LAW_CASES = {
    "paper": (PAPER_TEXT, ()),
    "saturating, tight boxes": (PAPER_TEXT, (
        "vessel.tau_max_surge_N=120.0", "vessel.tau_max_sway_N=90.0",
        "vessel.tau_max_yaw_N_m=5.0", "controller.vc_hat_max_m_s=0.3",
        'controller.phi_hat_bounds."Y_|r|v"=[-300.0, -200.0]',
        'controller.phi_hat_bounds."N_|r|r"=[-1500.0, 0.0]', "controller.gamma_dot_max_m_s=0.8")),
    "coupled, Fossen, offset circle": (
        _with_path('type = "circle"\nradius_m = 35.0\nclockwise = false\n',
                   _constant_speed(_coupled())), ("path.heading_offset_deg=10.0",)),
    "gerono, offset": (_with_path('type = "lemniscate_gerono"\na_m = 45.0\n'),
                       ("path.heading_offset_deg=-30.0",)),
    "line": (_with_path('type = "line"\nstart_north_m = 5.0\ncourse_deg = 30.0\n',
                        _constant_speed(PAPER_TEXT)), ()),
    "observer, schedule": (PAPER_TEXT, (
        "current.type=drift", "current.speed_rate_m_s_per_min=3.0",
        "controller.current_observer_rad_s=0.15", "controller.current_observer_reset_m=0.5",
        "controller.current_observer_start_rad_s=3.0", "controller.current_observer_decay=6.0")),
    "all terms known": (_all_known(), ()),
    "ardusub": ((CONFIGS / "ardusub-builtin.toml").read_text(encoding="utf-8"), ()),
}


def _law_scenarios(case: str, n: int):
    text, extra = LAW_CASES[case]
    rng = np.random.default_rng(zlib.crc32(case.encode()))
    out = []
    for i in range(n):
        sp, d = float(rng.uniform(0.0, 2.0)), float(rng.uniform(0.0, 2 * np.pi))
        sets = [f"current.north_m_s={sp * math.cos(d)!r}", f"current.east_m_s={sp * math.sin(d)!r}",
                f"initial.x_m={float(rng.uniform(-40.0, 40.0))!r}",
                f"initial.psi_deg={float(rng.uniform(0.0, 360.0))!r}",
                f"controller.K1=[{float(rng.uniform(0.02, 0.08))!r}, 0.04, 0.05]", *extra]
        if "observer" in case and i % 2:
            sets.append("controller.current_observer_start_rad_s=0.0")
        out.append(loads(text, source=f"{case} {i}", overrides=sets).scenario)
    return out


def _numpy_step(law, x, xp, dt):
    from controller.paths_batch import wrap_angles
    with np.errstate(all="ignore"):
        meas = (xp[0], xp[1], wrap_angles(xp[2]), xp[3], xp[4], xp[5])
        tau_cmd, xn, (pos, head) = law.step(list(x), meas, dt)
        tau = [np.maximum(-law.tm[i], np.minimum(law.tm[i], tau_cmd[i])) for i in range(3)]
    return tau_cmd, tau, xn, pos, head


@pytest.mark.parametrize("case", sorted(LAW_CASES))
def test_the_compiled_law_equals_the_numpy_law_bit_for_bit(case):
    """law_step against BatchAdaptiveLaw.step (and the loop's clamp of τ) on random states
    and measurements: ordinary ones, estimates on and beyond their bounds, v̂_c and γ̇ at
    their boxes, and ±0, ±∞, NaN and 1e300 among the inputs; every output, bit for bit."""
    b = Batch(_law_scenarios(case, 6), 5.0)
    law = b.law
    args = batch_kernel.law_args(law)
    rng = np.random.default_rng(3)
    x0 = np.array(b.xc0)
    nx, n = x0.shape
    specials = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e300, -1e300])
    for trial in range(60):
        x = x0 * rng.uniform(0.5, 1.5, x0.shape) + rng.normal(0.0, 0.5, x0.shape)
        xp = np.array(b.xp0) + rng.normal(0.0, 3.0, (6, n))
        xp[2] += rng.uniform(-20.0, 20.0, n)
        for j in range(law.n_u):  # estimates on, inside and beyond their bounds
            pick = rng.integers(0, 3, n)
            x[4 + j] = np.where(pick == 0, law.lo[j], np.where(pick == 1, law.hi[j], x[4 + j]))
        if trial % 3 == 1:  # v̂_c and γ̇ on their boxes
            x[2] = np.where(rng.random(n) < 0.5, law.vc_max, -law.vc_max)
            x[1] = np.where(rng.random(n) < 0.5, law.gd_max, -law.gd_max)
        if trial % 3 == 2:  # special values anywhere
            for arr in (x, xp):
                m = rng.random(arr.shape) < 0.08
                arr[m] = rng.choice(specials, int(m.sum()))
        ref = _numpy_step(law, x.copy(), xp.copy(), 0.05)
        got = batch_kernel.law_step(np.ascontiguousarray(x), np.ascontiguousarray(xp), 0.05,
                                    *args)
        for what, r, g in zip(("tau_cmd", "tau", "next state", "pos err", "head err"),
                              ref, got, strict=True):
            assert _same(np.array(r), g), (case, trial, what)


def test_the_law_comparison_can_fail():
    """The oracle above notices one reordered sum: τ's surge row with D and C ν_r swapped
    in a copy of the kernel's source differs from the numpy law."""
    import inspect
    src = inspect.getsource(batch_kernel._law_step)
    old = "t0 = -z1a - K2a * z2a - pv * r - D[0] + M[0, j] * m0\n"
    assert old in src
    src = src.replace(old, "t0 = -z1a - K2a * z2a - D[0] - pv * r + M[0, j] * m0\n")
    ns = dict(vars(batch_kernel))
    exec(compile(src, "mutant", "exec"), ns)
    mutant = batch_kernel.numba.njit(ns["_law_step"])
    b = Batch(_law_scenarios("paper", 6), 5.0)
    args = batch_kernel.law_args(b.law)
    rng = np.random.default_rng(9)
    differ = 0
    for _ in range(20):
        x = np.array(b.xc0) + rng.normal(0.0, 0.5, (len(b.xc0), 6))
        xp = np.array(b.xp0) + rng.normal(0.0, 3.0, (6, 6))
        ref = _numpy_step(b.law, x.copy(), xp.copy(), 0.05)
        got = mutant(x, xp, 0.05, *args)
        differ += not _same(np.array(ref[0]), got[0])
    assert differ >= 5


@pytest.mark.parametrize("case", ["saturating, tight boxes", "coupled, Fossen, offset circle",
                                  "gerono, offset", "line", "observer, schedule"])
def test_the_compiled_engine_runs_as_the_numpy_engine_bit_for_bit(case, monkeypatch):
    """Whole batch runs (20 s) with the compiled law (and, for a constant current, the
    compiled plant) against the numpy engine: every plant row and every figure."""
    scs = _law_scenarios(case, 5)
    monkeypatch.setenv(batch_kernel.ENV, "numpy")
    assert not Batch(scs, 1.0).use_law_kernel()
    ref = Batch(scs, 20.0).run(record=True)
    monkeypatch.setenv(batch_kernel.ENV, "")
    b = Batch(scs, 20.0)
    assert b.use_law_kernel() and b.use_kernel() is (b.current.kind == "constant")
    got = b.run(record=True)
    assert _same(ref.plant_rows, got.plant_rows)
    assert _same(ref.pos_err_rows, got.pos_err_rows)
    assert ref.metrics.keys() == got.metrics.keys()
    for k in ref.metrics:
        assert _same(ref.metrics[k], got.metrics[k]), k
