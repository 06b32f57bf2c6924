"""sim.batch_kernel (numba, the optional extra [fast]) against the numpy path of sim.batch:
the same plant trajectories and metrics, bit for bit. Skipped without numba."""

import dataclasses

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
