"""SITL in one command: the bundled plant and the bridge as separate processes on loopback.

The plant listens on ``udpin:127.0.0.1:0`` (the OS picks a free port) and prints
``READY host:port``; the bridge then connects with ``udpout:`` to that port. When the
plant has simulated the duration it exits; the bridge is stopped with SIGTERM (it
sends zero thrust, closes its logs and exits 0). The run's rows are then built from
the plant's truth (its truth CSV) and the bridge's controller state (its state CSV),
matched on the vehicle clock, in the same format as ``vesselguide sim``.

While it runs, the bridge's status lines (its stderr, in the work folder) are read as
they come and shown as progress lines (simulated time, path error, current estimate).
The children run in their own process group, so a Ctrl-C reaches only ``sitl``; when
``stop`` is set (the command line sets it on SIGINT or SIGTERM) the plant is stopped
first (it closes its truth CSV), then the bridge, and the rows simulated so far are
returned with ``interrupted`` set. The temporary folder is removed in every case.
"""

from __future__ import annotations

import csv
import os
import re
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from controller.interface import named
from controller.registry import build as build_controller
from sim.config import Config
from sim.runner import columns, make_row, measurement_of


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
    interrupted: bool = False  # stopped by ``stop`` before the duration was simulated


def _cli() -> list[str]:
    return [sys.executable, "-m", "bridge.cli"]


class _Interrupted(Exception):
    """``stop`` was set while waiting for the plant."""


def _read_ready(proc: subprocess.Popen, timeout_s: float,
                stop: threading.Event | None = None) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    buf = ""
    while time.monotonic() < deadline:
        if stop is not None and stop.is_set():
            sel.close()
            raise _Interrupted
        if proc.poll() is not None and not sel.select(0):
            break
        for _ in sel.select(min(0.1, max(0.0, deadline - time.monotonic()))):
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


_STATUS = re.compile(r"t=(?P<t>[-+0-9.eE]+) s path error (?P<err>[-+0-9.eE]+) m"
                     r".*?current \((?P<vc>[^)]*)\) m/s")


def progress_line(status: str, duration_s: float) -> str | None:
    """A progress line from one of the bridge's status lines (None if it has no step yet)."""
    m = _STATUS.search(status)
    if m is None:
        return None
    t = float(m["t"])
    pct = 100.0 * t / duration_s if duration_s > 0 else 0.0
    return (f"sitl: t = {t:.0f} of {duration_s:g} s simulated ({pct:3.0f} %), path error "
            f"{float(m['err']):.3f} m, current estimate ({m['vc']}) m/s N,E")


class _Tail:
    """New complete lines of a file another process appends to."""

    def __init__(self, path: Path):
        self._fh = open(path, encoding="utf-8", errors="replace")  # noqa: SIM115
        self._part = ""

    def lines(self) -> list[str]:
        text = self._part + self._fh.read()
        *done, self._part = text.split("\n")
        return done

    def close(self) -> None:
        self._fh.close()


def _stop_child(proc: subprocess.Popen | None, sig: int, wait_s: float) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_sitl(*, config: Config, config_path: str, duration_s: float | None = None,
             encoder: str | None = None, velocity_source: str | None = None,
             position_source: str | None = None,
             time_mode: str = "lockstep", speedup: float = 1.0, tlog_path: str | None = None,
             signing_key: str | None = None, overrides: tuple[str, ...] = (),
             extra_plant_args: tuple[str, ...] = (),
             extra_bridge_args: tuple[str, ...] = (), work_dir: str | None = None,
             sample_period_s: float | None = None, timeout_s: float | None = None,
             log=lambda line: print(line, file=sys.stderr, flush=True),
             progress=None, stop: threading.Event | None = None) -> SitlResult:
    """Run plant and bridge to the end of the simulated duration, or until ``stop`` is set.

    ``progress`` (default: ``log``) gets a line for each of the bridge's status lines.
    """
    sc = config.scenario
    T = sc.duration_s if duration_s is None else duration_s
    progress = log if progress is None else progress
    stop = stop if stop is not None else threading.Event()
    tmp = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="vesselguide-sitl-"))
    try:
        return _run(config, config_path, T, encoder, velocity_source, position_source,
                    time_mode, speedup, tlog_path, signing_key, overrides, extra_plant_args,
                    extra_bridge_args, tmp, sample_period_s, timeout_s, log, progress, stop)
    finally:
        if not work_dir:  # a --log path given by the user lies outside tmp and is kept
            shutil.rmtree(tmp, ignore_errors=True)


def _run(config, config_path, T, encoder, velocity_source, position_source, time_mode,
         speedup, tlog_path, signing_key, overrides, extra_plant_args, extra_bridge_args,
         tmp: Path, sample_period_s, timeout_s, log, progress,
         stop: threading.Event) -> SitlResult:
    sc = config.scenario
    tmp.mkdir(parents=True, exist_ok=True)
    truth_csv, state_csv = tmp / "truth.csv", tmp / "states.csv"
    tlog = tlog_path or str(tmp / "run.tlog")
    Path(tlog).unlink(missing_ok=True)  # a SITL run's log is its own, like its CSV
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the folder holding bridge/
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    plant_cmd = [*_cli(), "plant", config_path, "--listen", "udpin:127.0.0.1:0",
                 "--time", time_mode, "--speedup", str(speedup), "--duration", str(T),
                 "--truth", str(truth_csv), *extra_plant_args]
    bridge_cmd = [*_cli(), "bridge", config_path, "--log", tlog, "--state-csv", str(state_csv),
                  *(["--encoder", encoder] if encoder else []),
                  *(["--velocity-source", velocity_source] if velocity_source else []),
                  *(["--position-source", position_source] if position_source else []),
                  "--controller", sc.controller_type, *extra_bridge_args]
    if signing_key:
        plant_cmd += ["--signing-key", signing_key]
        bridge_cmd += ["--signing-key", signing_key]
    for item in overrides:
        plant_cmd += ["--set", item]
        bridge_cmd += ["--set", item]
    if time_mode != "realtime":  # the plant takes --speedup only in realtime
        i = plant_cmd.index("--speedup")
        del plant_cmd[i:i + 2]
    if timeout_s is None:
        timeout_s = 60.0 + (T / speedup if time_mode == "realtime" else T)
    t0 = time.perf_counter()
    plant_err = open(tmp / "plant.stderr", "w+")  # noqa: SIM115
    bridge_err = open(tmp / "bridge.stderr", "w+")  # noqa: SIM115
    # own process group: a terminal's Ctrl-C reaches sitl only, which stops them in order
    plant = subprocess.Popen(plant_cmd, stdout=subprocess.PIPE, stderr=plant_err, text=True,
                             env=env, stdin=subprocess.DEVNULL, process_group=0)
    bridge = None
    tail = None
    interrupted = False
    try:
        try:
            addr = _read_ready(plant, 30.0, stop)
        except _Interrupted:
            raise SitlError("interrupted before the plant was ready: nothing simulated") \
                from None
        bridge = subprocess.Popen([*bridge_cmd[:4], "--connect", f"udpout:{addr}",
                                   *bridge_cmd[4:]], stdout=subprocess.DEVNULL,
                                  stderr=bridge_err, text=True, env=env,
                                  stdin=subprocess.DEVNULL, process_group=0)
        tail = _Tail(tmp / "bridge.stderr")
        pace = f"realtime {speedup:g}x" if time_mode == "realtime" else time_mode
        log(f"sitl: plant on {addr} ({pace}), bridge started; simulating {T:g} s")
        deadline = time.monotonic() + timeout_s
        while plant.poll() is None:
            for line in tail.lines():
                shown = progress_line(line, T)
                if shown:
                    progress(shown)
            if stop.is_set():
                interrupted = True
                _stop_child(plant, signal.SIGINT, 15.0)  # it closes its truth CSV
                break
            if bridge.poll() is not None:  # a dead bridge would stall a lockstep plant
                plant.send_signal(signal.SIGTERM)
                plant.wait(timeout=15.0)
                bridge_err.seek(0)
                last = (bridge_err.read().strip().splitlines() or ["(no output)"])[-1]
                raise SitlError(f"the bridge exited early with status {bridge.returncode}: "
                                f"{last}")
            if time.monotonic() > deadline:
                raise SitlError(f"the plant did not finish within {timeout_s:.0f} s")
            stop.wait(0.05)
        interrupted = interrupted or stop.is_set()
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
        if tail is not None:
            tail.close()
        plant_err.seek(0)
        bridge_err.seek(0)
        p_err, b_err = plant_err.read(), bridge_err.read()
        plant_err.close()
        bridge_err.close()
    wall = time.perf_counter() - t0
    if plant.returncode != 0 and not interrupted:
        raise SitlError(f"the plant exited with status {plant.returncode}: "
                        + (p_err.strip().splitlines() or ["(no output)"])[-1])
    if not truth_csv.exists() or not state_csv.exists():
        if interrupted:
            return SitlResult([], columns(sc.model.unknown_names), wall, plant.returncode,
                              bridge.returncode, p_err, b_err, 0, True)
        raise SitlError("the run left no truth or state log")
    rows, steps = merge_rows(config, _read(truth_csv), _read(state_csv),
                             sample_period_s or sc.sample_period_s)
    return SitlResult(rows, columns(sc.model.unknown_names), wall, plant.returncode,
                      bridge.returncode if bridge else -1, p_err, b_err, steps, interrupted)


def _read(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        # a row cut short (a child killed mid-write) has None cells: leave it out
        return [{k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(fh)
                if None not in r.values() and None not in r]


def merge_rows(config: Config, truth: list[dict], states: list[dict],
               sample_period_s: float) -> tuple[list[dict], int]:
    """Rows at each sample time from the plant's truth and the bridge's controller state.

    For a sample time t the truth row at t (τ = the wrench applied from t on) is paired
    with the newest controller state at or before t; path errors and V4 are recomputed
    from the truth, as in ``vesselguide sim``.
    """
    sc = config.scenario
    ctrl = build_controller(sc.controller_type, sc)  # the controller the bridge ran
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
        state = ctrl.unflatten([st[f.name] for f in ctrl.state_fields])
        xc = ctrl.flatten(state)
        xp = (tr["x"], tr["y"], tr["psi"], tr["u_r"], tr["v_r"], tr["r"])
        meas = measurement_of(xp)
        ev = ctrl.evaluate(state, meas)
        tau = (tr["tau_u"], tr["tau_v"], tr["tau_r"])
        sat = bool(st.get("sat_u") or st.get("sat_v") or st.get("sat_r"))
        V4 = ctrl.lyapunov(xc, meas, sc.current_ned, sc.phi_u_true)
        out.append(make_row(sc, t_ms / 1000.0, xp, named(ctrl, state), tau, ev.diagnostics,
                            sat, V4))
    return out, len(states)
