"""Anchors for issue 24's ratios, measured in the same run as the figure they divide.

* :class:`SupplyVesselStep` — the work of one time step of the offshore supply vessel in
  Thor I. Fossen's *Python Vehicle Simulator* (PythonVehicleSimulator, MIT licence): the
  76.2 m vessel of Fossen, Sagatun & Sørensen (1996) with the 3-DOF matrices of Fossen
  (2021), *Handbook of Marine Craft Hydrodynamics and Motion Control*, App. D, four
  propellers with first-order revolution dynamics, forward Euler for the velocities and
  for the 6-DOF pose. It is written here from that published model and the operations that
  simulator performs per step (numpy arrays built per step, numpy matrix products, the
  propeller loop in Python), not copied from its source: this repository carries none of
  its code. What is timed is the step alone (the vessel's ``dynamics`` and the pose's
  Euler update), not the simulator's data logging.
* :func:`sim_process_wall` — one whole-process ``vesselguide sim`` of a config, start-up
  included: what a user waits for one run.

Both are plain functions of this module, imported by :mod:`benchmarks.suite`.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .stats import percentile

ROOT = Path(__file__).resolve().parent.parent


class SupplyVesselStep:
    """One forward-Euler step of the supply vessel (see the module docstring).

    State: pose η (6: x, y, z, φ, θ, ψ), velocity ν (6), propeller revolutions n (4,
    RPM); input: commanded revolutions. Thrust of a propeller K_i |n_i| n_i, mapped to
    (X, Y, N) by the thruster configuration; ν̇ = M⁻¹ (τ − D ν_r) in surge, sway and yaw
    with ν_r relative to a constant current given in NED (speed, direction).
    """

    def __init__(self, current_speed_m_s: float = 0.5, current_dir_rad: float = 0.3):
        length, mass, g = 76.2, 6000.0e3, 9.81
        self.t_n = 1.0                                         # revolution time constant [s]
        self.n_max = np.array([250.0, 250.0, 160.0, 160.0])    # RPM limits
        gain = np.diag([2.4, 2.4, 17.6, 17.6])                 # thrust coefficients
        config = np.array([[0.0, 0.0, 1.0, 1.0], [1.0, 1.0, 0.0, 0.0],
                           [30.0, 22.0, -length / 2, length / 2]])
        self.b = config @ gain
        scale = np.diag([1.0, 1.0, length])                    # "bis" scaling back to SI
        m_bis = np.array([[1.1274, 0.0, 0.0], [0.0, 1.8902, -0.0744], [0.0, -0.0744, 0.1278]])
        d_bis = np.array([[0.0358, 0.0, 0.0], [0.0, 0.1183, -0.0124], [0.0, -0.0041, 0.0308]])
        self.m_inv = np.linalg.inv(mass * scale @ m_bis @ scale)
        self.d = mass * math.sqrt(g / length) * scale @ d_bis @ scale
        self.v_c, self.beta_c = current_speed_m_s, current_dir_rad

    def initial(self):
        return np.zeros(6), np.zeros(6), np.zeros(4)

    def step(self, eta, nu, n, n_cmd, h: float):
        """(η, ν, n) after ``h`` seconds with ``n_cmd`` commanded."""
        # the velocities: current in body axes, propeller thrust, 3-DOF dynamics
        rel = self.beta_c - eta[5]
        nu_r = nu - np.array([self.v_c * math.cos(rel), self.v_c * math.sin(rel),
                              0.0, 0.0, 0.0, 0.0])
        n = np.array(n, float)
        thrust = np.zeros(4)
        for i in range(4):
            n[i] = min(max(n[i], -self.n_max[i]), self.n_max[i])
            thrust[i] = abs(n[i]) * n[i]
        tau = self.b @ thrust
        acc = self.m_inv @ (tau - self.d @ np.array([nu_r[0], nu_r[1], nu_r[5]]))
        nu_next = nu + h * np.array([acc[0], acc[1], 0.0, 0.0, 0.0, acc[2]])
        n_next = n + h * (n_cmd - n) / self.t_n
        # the pose: zyx Euler angles, linear and angular velocity rotated, forward Euler
        cf, sf = math.cos(eta[3]), math.sin(eta[3])
        ct, st = math.cos(eta[4]), math.sin(eta[4])
        cp, sp = math.cos(eta[5]), math.sin(eta[5])
        rot = np.array([[cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
                        [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
                        [-st, ct * sf, ct * cf]])
        att = np.array([[1.0, sf * st / ct, cf * st / ct], [0.0, cf, -sf],
                        [0.0, sf / ct, cf / ct]])
        eta_next = np.array(eta)
        eta_next[0:3] = eta[0:3] + h * (rot @ nu_next[0:3])
        eta_next[3:6] = eta[3:6] + h * (att @ nu_next[3:6])
        return eta_next, nu_next, n_next


def time_supply_step(n_steps: int, repeats: int, h: float = 0.02) -> list[float]:
    """Per repeat, the median µs of :meth:`SupplyVesselStep.step`, one call at a time
    (``perf_counter_ns``, as :func:`benchmarks.inprocess.time_plant_step`), along a run
    of ``n_steps`` from rest with the main propellers at 100 RPM then all at 50 RPM."""
    vessel = SupplyVesselStep()
    clock = time.perf_counter_ns
    out = []
    for _ in range(repeats):
        eta, nu, n = vessel.initial()
        ns = []
        for k in range(n_steps):
            cmd = np.array([0.0, 0.0, 100.0, 100.0]) if k < n_steps // 2 else \
                np.array([50.0, 50.0, 50.0, 50.0])
            t0 = clock()
            eta, nu, n = vessel.step(eta, nu, n, cmd, h)
            ns.append(clock() - t0)
        if not np.all(np.isfinite(eta)):
            raise RuntimeError("the supply-vessel anchor diverged")
        out.append(percentile(ns, 50) / 1e3)
    return out


def sim_process_wall(config: Path, duration_s: float, repeats: int) -> list[float]:
    """Wall [s] of ``python -m bridge.cli sim CONFIG --duration D`` per repeat, the
    process's start-up and its CSV and summary written to a temporary folder included."""
    walls = []
    with tempfile.TemporaryDirectory(prefix="vesselguide-anchor-") as tmp:
        for i in range(repeats):
            cmd = [sys.executable, "-m", "bridge.cli", "sim", str(config),
                   "--duration", f"{duration_s:g}", "--out", str(Path(tmp) / f"{i}.csv"),
                   "--summary", str(Path(tmp) / f"{i}.json")]
            t0 = time.perf_counter()
            r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            if r.returncode != 0:
                raise RuntimeError(f"vesselguide sim failed ({r.returncode}): "
                                   f"{r.stderr[-1000:]}")
    return walls
