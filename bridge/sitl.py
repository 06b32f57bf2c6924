"""SITL in one command: the bundled plant and the bridge as separate processes on loopback.

The plant listens on ``udpin:127.0.0.1:0`` (the OS picks a free port) and prints
``READY host:port``; the bridge then connects with ``udpout:`` to that port. When the
plant has simulated the duration it exits; the bridge is stopped with SIGTERM (it
sends zero thrust, closes its logs and exits 0). The run's rows are then built from
the plant's truth (its truth CSV) and the bridge's controller state (its state CSV),
matched on the vehicle clock, in the same format as ``vesselguide sim``.
"""

from __future__ import annotations

import csv
import os
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from controller.adaptive import ControllerState
from sim.runner import columns, make_row, measurement_of

from .config import Config


class SitlError(Exception):
    """A SITL run that could not be completed (one line for the user)."""


@dataclass
class SitlResult:
    rows: list[dict]
    columns: tuple[str, ...]
    wall_s: float
    plant_returncode: int
    bridge_returncode: int
    plant_stderr: str
    bridge_stderr: str
    steps: int


def _cli() -> list[str]:
    return [sys.executable, "-m", "bridge.cli"]


def _read_ready(proc: subprocess.Popen, timeout_s: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    buf = ""
    while time.monotonic() < deadline:
        if proc.poll() is not None and not sel.select(0):
            break
        for _ in sel.select(max(0.0, deadline - time.monotonic())):
            line = proc.stdout.readline()
            if not line:
                break
            buf += line
            if line.startswith("READY "):
                sel.close()
                return line.split()[1].strip()
    sel.close()
    raise SitlError(f"the plant did not report READY within {timeout_s:.0f} s"
                    + (f" (exit status {proc.returncode})" if proc.poll() is not None else ""))


def run_sitl(*, config: Config, config_path: str, duration_s: float | None = None,
             encoder: str | None = None, velocity_source: str | None = None,
             position_source: str | None = None,
             time_mode: str = "lockstep", speedup: float = 1.0, tlog_path: str | None = None,
             signing_key: str | None = None, overrides: tuple[str, ...] = (),
             extra_plant_args: tuple[str, ...] = (),
             extra_bridge_args: tuple[str, ...] = (), work_dir: str | None = None,
             sample_period_s: float | None = None, timeout_s: float | None = None,
             log=lambda line: print(line, file=sys.stderr, flush=True)) -> SitlResult:
    sc = config.scenario
    T = sc.duration_s if duration_s is None else duration_s
    tmp = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="vesselguide-sitl-"))
    tmp.mkdir(parents=True, exist_ok=True)
    truth_csv, state_csv = tmp / "truth.csv", tmp / "states.csv"
    tlog = tlog_path or str(tmp / "run.tlog")
    Path(tlog).unlink(missing_ok=True)  # a SITL run's log is its own, like its CSV
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    plant_cmd = [*_cli(), "plant", config_path, "--listen", "udpin:127.0.0.1:0",
                 "--time", time_mode, "--speedup", str(speedup), "--duration", str(T),
                 "--truth", str(truth_csv), *extra_plant_args]
    bridge_cmd = [*_cli(), "bridge", config_path, "--log", tlog, "--state-csv", str(state_csv),
                  *(["--encoder", encoder] if encoder else []),
                  *(["--velocity-source", velocity_source] if velocity_source else []),
                  *(["--position-source", position_source] if position_source else []),
                  *extra_bridge_args]
    if signing_key:
        plant_cmd += ["--signing-key", signing_key]
        bridge_cmd += ["--signing-key", signing_key]
    for item in overrides:
        plant_cmd += ["--set", item]
        bridge_cmd += ["--set", item]
    if timeout_s is None:
        timeout_s = 60.0 + (T / speedup if time_mode == "realtime" else T)
    t0 = time.perf_counter()
    plant_err = open(tmp / "plant.stderr", "w+")  # noqa: SIM115
    bridge_err = open(tmp / "bridge.stderr", "w+")  # noqa: SIM115
    plant = subprocess.Popen(plant_cmd, stdout=subprocess.PIPE, stderr=plant_err, text=True,
                             env=env, stdin=subprocess.DEVNULL)
    bridge = None
    try:
        addr = _read_ready(plant, 30.0)
        bridge = subprocess.Popen([*bridge_cmd[:4], "--connect", f"udpout:{addr}",
                                   *bridge_cmd[4:]], stdout=subprocess.DEVNULL,
                                  stderr=bridge_err, text=True, env=env,
                                  stdin=subprocess.DEVNULL)
        log(f"sitl: plant on {addr} ({time_mode}), bridge started; simulating {T:g} s")
        deadline = time.monotonic() + timeout_s
        while plant.poll() is None:
            if bridge.poll() is not None:  # a dead bridge would stall a lockstep plant
                plant.send_signal(signal.SIGTERM)
                plant.wait(timeout=15.0)
                bridge_err.seek(0)
                last = (bridge_err.read().strip().splitlines() or ["(no output)"])[-1]
                raise SitlError(f"the bridge exited early with status {bridge.returncode}: "
                                f"{last}")
            if time.monotonic() > deadline:
                raise SitlError(f"the plant did not finish within {timeout_s:.0f} s")
            time.sleep(0.05)
        if bridge.poll() is None:
            bridge.send_signal(signal.SIGTERM)
        try:
            bridge.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            bridge.kill()
            bridge.wait()
            raise SitlError("the bridge did not stop within 15 s of SIGTERM") from None
    finally:
        for p in (plant, bridge):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        if plant.stdout:
            plant.stdout.close()
    wall = time.perf_counter() - t0
    plant_err.seek(0)
    bridge_err.seek(0)
    p_err, b_err = plant_err.read(), bridge_err.read()
    plant_err.close()
    bridge_err.close()
    if plant.returncode != 0:
        raise SitlError(f"the plant exited with status {plant.returncode}: "
                        + (p_err.strip().splitlines() or ["(no output)"])[-1])
    if not truth_csv.exists() or not state_csv.exists():
        raise SitlError("the run left no truth or state log")
    rows, steps = merge_rows(config, _read(truth_csv), _read(state_csv),
                             sample_period_s or sc.sample_period_s)
    if not work_dir:  # a --log path given by the user lies outside tmp and is kept
        shutil.rmtree(tmp, ignore_errors=True)
    return SitlResult(rows, columns(sc.model.unknown_names), wall, plant.returncode,
                      bridge.returncode if bridge else -1, p_err, b_err, steps)


def _read(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(fh)]


def merge_rows(config: Config, truth: list[dict], states: list[dict],
               sample_period_s: float) -> tuple[list[dict], int]:
    """Rows at each sample time from the plant's truth and the bridge's controller state.

    For a sample time t the truth row at t (τ = the wrench applied from t on) is paired
    with the newest controller state at or before t; path errors and V4 are recomputed
    from the truth, as in ``vesselguide sim``.
    """
    sc = config.scenario
    names = sc.model.unknown_names
    ctrl = sc.controller
    by_t = {round(r["t_ms"]): r for r in states}
    times = sorted(by_t)
    step_ms = round(sample_period_s * 1000)
    out = []
    j = 0
    for tr in truth:
        t_ms = round(tr["t_ms"])
        if t_ms % step_ms:
            continue
        while j + 1 < len(times) and times[j + 1] <= t_ms:
            j += 1
        if not times or times[j] > t_ms:
            continue
        st = by_t[times[j]]
        xc = ControllerState(st["gamma"], st["gamma_dot"], (st["vc_hat_n"], st["vc_hat_e"]),
                             tuple(st[f"phi_hat_{n}"] for n in names),
                             (st["xi_u"], st["xi_v"], st["xi_r"]),
                             (st["chi_u"], st["chi_v"], st["chi_r"])).as_tuple()
        xp = (tr["x"], tr["y"], tr["psi"], tr["u_r"], tr["v_r"], tr["r"])
        meas = measurement_of(xp)
        ev = ctrl.evaluate(xc, meas)
        tau = (tr["tau_u"], tr["tau_v"], tr["tau_r"])
        sat = bool(st.get("sat_u") or st.get("sat_v") or st.get("sat_r"))
        V4 = ctrl.lyapunov_V4(xc, meas, sc.current_ned, sc.phi_u_true)
        out.append(make_row(sc, t_ms / 1000.0, xp, xc, tau, ev.diagnostics, sat, V4))
    return out, len(states)
