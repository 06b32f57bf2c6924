"""SITL in one command: the bundled plant and the bridge as separate processes on loopback.

The plant listens on ``udpin:127.0.0.1:0`` (the OS picks a free port) and prints
``READY host:port``; the bridge then connects with ``udpout:`` to that port. When the
plant has simulated the duration it exits; the bridge is stopped with SIGTERM (it
sends zero thrust, closes its logs and exits 0). The run's rows are then built from
the plant's truth (its truth CSV) and the bridge's controller state (its state CSV),
matched on the vehicle clock, in the same format as ``vesselguide sim``
(``bridge.sitl.truth``). :class:`SitlRun` is what the run is asked for; it builds the two
children's command lines (``bridge.sitl.children`` starts and stops them).

While it runs, the bridge's status lines (its stderr, in the work folder) are read as
they come and shown as progress lines (simulated time, path error, current estimate).
The children run in their own process group, so a Ctrl-C reaches only ``sitl``; when
``stop`` is set (the command line sets it on SIGINT or SIGTERM) the plant is stopped
first (it closes its truth CSV), then the bridge, and the rows simulated so far are
returned with ``interrupted`` set. The temporary folder is removed in every case.

A run that cannot work is said before it starts (:func:`id_mismatch`: the bridge's ids
against the plant's, both sides named), and the plant's own reason for a stall (setpoints
ignored from another system, a bad signature) is relayed from its stderr as it comes.
"""

from __future__ import annotations

import csv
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
from functools import partial
from pathlib import Path

from bridge.sitl.children import Tail, child_env, cli, kill_child, last_line, read_back, stop_child
from bridge.sitl.truth import merge, on_truth_grid
from sim.config import Config
from sim.output import read_csv
from sim.runner import columns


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


def id_mismatch(config: Config) -> str | None:
    """Why the bundled plant would ignore this config's bridge (None if it would not): the
    bridge's ``system_id`` against the plant's ``gcs_system_id`` (the plant, as ArduPilot,
    takes setpoints only from its ground station), and the vehicle ids the bridge expects
    against the plant's own. Raises ConfigError for a bad section."""
    from bridge.core.settings import bridge_settings
    from sim.plant_config import plant_settings

    b, p = bridge_settings(config), plant_settings(config)
    if b.system_id != p.gcs_system_id:
        return (f"bridge.system_id = {b.system_id} but the plant takes setpoints only from "
                f"plant.gcs_system_id = {p.gcs_system_id} (as ArduPilot's MAV_GCS_SYSID): "
                "every setpoint would be ignored; set both alike")
    if b.vehicle_system_id != p.system_id:
        return (f"bridge.vehicle_system_id = {b.vehicle_system_id} but the plant is "
                f"plant.system_id = {p.system_id}: the bridge would hear no vehicle")
    return None


#: the plant's stderr lines that explain a stall, relayed by ``sitl`` as they come
_PLANT_REASONS = re.compile(r"ignoring |bad signature")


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


@dataclass(frozen=True)
class SitlRun:
    """What a bundled SITL run is asked for (the arguments of :func:`run_sitl` that shape
    the children's command lines and the run's length)."""

    config: Config
    config_path: str
    duration_s: float
    encoder: str | None = None
    velocity_source: str | None = None
    position_source: str | None = None
    time_mode: str = "lockstep"
    speedup: float = 1.0
    signing_key: str | None = None
    overrides: tuple[str, ...] = ()
    extra_plant_args: tuple[str, ...] = ()
    extra_bridge_args: tuple[str, ...] = ()
    sample_period_s: float | None = None

    @property
    def realtime(self) -> bool:
        return self.time_mode == "realtime"

    def default_timeout_s(self) -> float:
        return 60.0 + (self.duration_s / self.speedup if self.realtime else self.duration_s)

    def _shared_args(self) -> list[str]:
        """What both children are given: the signing key and the ``--set`` overrides."""
        signing = ["--signing-key", self.signing_key] if self.signing_key else []
        return [*signing, *(a for item in self.overrides for a in ("--set", item))]

    def plant_command(self, truth_csv: Path) -> list[str]:
        """``vesselguide plant``, listening on a port the OS picks (``--speedup`` paces
        realtime only)."""
        pace = ["--speedup", str(self.speedup)] if self.realtime else []
        return [*cli("plant"), self.config_path, "--listen", "udpin:127.0.0.1:0",
                "--time", self.time_mode, *pace, "--duration", str(self.duration_s),
                "--truth", str(truth_csv), *self.extra_plant_args, *self._shared_args()]

    def bridge_command(self, plant_addr: str, tlog: str, state_csv: Path) -> list[str]:
        """``vesselguide bridge``, connected to the plant's address."""
        sources = [*(["--encoder", self.encoder] if self.encoder else []),
                   *(["--velocity-source", self.velocity_source] if self.velocity_source
                     else []),
                   *(["--position-source", self.position_source] if self.position_source
                     else [])]
        return [*cli("bridge"), "--connect", f"udpout:{plant_addr}", self.config_path,
                "--log", tlog, "--out", str(state_csv), *sources,
                "--controller", self.config.scenario.controller_type,
                *self.extra_bridge_args, *self._shared_args()]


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

    Parameters: as ``vesselguide sitl``'s options (``duration_s`` None: the scenario's);
    ``work_dir`` keep the children's files there (None: a temporary folder, removed);
    ``timeout_s`` for the whole run (None: 60 s more than it should take); ``log`` gets the
    run's own lines, ``progress`` (default: ``log``) a line for each of the bridge's status
    lines; ``stop`` set it to end the run early (``interrupted`` in the result).

    Returns: :class:`SitlResult`. Raises SitlError (a run that could not be completed).
    """
    run = SitlRun(config=config, config_path=config_path,
                  duration_s=config.scenario.duration_s if duration_s is None else duration_s,
                  encoder=encoder, velocity_source=velocity_source,
                  position_source=position_source, time_mode=time_mode, speedup=speedup,
                  signing_key=signing_key, overrides=overrides,
                  extra_plant_args=extra_plant_args, extra_bridge_args=extra_bridge_args,
                  sample_period_s=sample_period_s)
    work = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="vesselguide-sitl-"))
    try:
        return _run(run, work=work, tlog_path=tlog_path,
                    timeout_s=run.default_timeout_s() if timeout_s is None else timeout_s,
                    log=log, progress=log if progress is None else progress,
                    stop=stop if stop is not None else threading.Event())
    finally:
        if not work_dir:  # a --log path given by the user lies outside work and is kept
            shutil.rmtree(work, ignore_errors=True)


class _Children:
    """The plant and the bridge of a run, with their stderr files in the work folder."""

    def __init__(self, work: Path):
        self.plant: subprocess.Popen | None = None
        self.bridge: subprocess.Popen | None = None
        self.tail: Tail | None = None
        self.bridge_err_path = work / "bridge.stderr"
        self.plant_err = open(work / "plant.stderr", "w+")  # noqa: SIM115
        self.bridge_err = open(self.bridge_err_path, "w+")  # noqa: SIM115
        self.plant_tail = Tail(work / "plant.stderr")

    def start(self, cmd: list[str], stderr, **kw) -> subprocess.Popen:
        # own process group: a terminal's Ctrl-C reaches sitl only, which stops them in order
        return subprocess.Popen(cmd, stderr=stderr, text=True, env=child_env(),
                                stdin=subprocess.DEVNULL, process_group=0, **kw)

    def close(self) -> tuple[str, str]:
        """Kill what still runs, close the pipes; (plant's stderr, bridge's stderr)."""
        kill_child(self.plant)
        kill_child(self.bridge)
        if self.plant is not None and self.plant.stdout:
            self.plant.stdout.close()
        if self.tail is not None:
            self.tail.close()
        self.plant_tail.close()
        errs = read_back(self.plant_err), read_back(self.bridge_err)
        self.plant_err.close()
        self.bridge_err.close()
        return errs


def _run(run: SitlRun, *, work: Path, tlog_path: str | None, timeout_s: float, log,
         progress, stop: threading.Event) -> SitlResult:
    work.mkdir(parents=True, exist_ok=True)
    truth_csv, state_csv = work / "truth.csv", work / "states.csv"
    tlog = tlog_path or str(work / "run.tlog")
    Path(tlog).unlink(missing_ok=True)  # a SITL run's log is its own, like its CSV
    t0 = time.perf_counter()
    kids = _Children(work)
    try:
        kids.plant = kids.start(run.plant_command(truth_csv), kids.plant_err,
                                stdout=subprocess.PIPE)
        try:
            addr = _read_ready(kids.plant, 30.0, stop)
        except _Interrupted:
            raise SitlError("interrupted before the plant was ready: nothing simulated") \
                from None
        kids.bridge = kids.start(run.bridge_command(addr, tlog, state_csv), kids.bridge_err,
                                 stdout=subprocess.DEVNULL)
        kids.tail = Tail(kids.bridge_err_path)
        pace = f"realtime {run.speedup:g}x" if run.realtime else run.time_mode
        log(f"sitl: plant on {addr} ({pace}), bridge started; simulating {run.duration_s:g} s")
        interrupted = _watch(run, kids, timeout_s, progress, stop, log)
        stop_child(kids.bridge, wait_s=15.0, timeout_error=SitlError(
            "the bridge did not stop within 15 s of SIGTERM"))
    finally:
        p_err, b_err = kids.close()
    sc = run.config.scenario
    result = partial(SitlResult, columns=columns(sc.model.unknown_names),
                     wall_s=time.perf_counter() - t0, plant_returncode=kids.plant.returncode,
                     bridge_returncode=kids.bridge.returncode if kids.bridge else -1,
                     plant_stderr=p_err, bridge_stderr=b_err, interrupted=interrupted)
    if kids.plant.returncode != 0 and not interrupted:
        raise SitlError(f"the plant exited with status {kids.plant.returncode}: "
                        + last_line(p_err))
    if not truth_csv.exists() or not state_csv.exists():
        if interrupted:
            return result(rows=[], steps=0)
        raise SitlError("the run left no truth or state log")
    truth, states, n_states = read_logs(truth_csv, state_csv,
                                        run.sample_period_s or sc.sample_period_s)
    rows = merge(run.config, on_truth_grid(truth, run.sample_period_s or sc.sample_period_s),
                 states)
    return result(rows=rows, steps=n_states)


def _times(path: Path) -> tuple[list[int], int]:
    """The rounded ``t_ms`` of a CSV's complete rows, and their number (cells not converted)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rd = csv.reader(fh)
        cols = next(rd, [])
        if "t_ms" not in cols:
            return [], 0
        i, n = cols.index("t_ms"), len(cols)
        times = [round(float(rec[i])) for rec in rd if len(rec) == n and rec[i] != ""]
    return times, len(times)


def read_logs(truth_csv: Path, state_csv: Path, sample_period_s: float
              ) -> tuple[list[dict], list[dict], int]:
    """The truth rows on the sample grid, the state rows :func:`merge` pairs with them (the
    newest at or before each grid time) and the number of state rows: the rows a merge
    uses, read as ``read_csv`` reads them, the others only counted (a 600 s run's logs
    hold 12 000 rows each, of which the table uses 601). A row cut short (a child killed
    mid-write) is left out."""
    step_ms = round(sample_period_s * 1000)

    truth = _read_where(truth_csv, lambda t: t % step_ms == 0)
    grid = sorted({round(r["t_ms"]) for r in truth})
    times, n_states = _times(state_csv)
    ordered = sorted(set(times))
    needed: set[int] = set()
    j = -1
    for g in grid:  # the newest state time at or before each grid time
        while j + 1 < len(ordered) and ordered[j + 1] <= g:
            j += 1
        if j >= 0:
            needed.add(ordered[j])
    states = _read_where(state_csv, needed.__contains__)
    return truth, states, n_states


def _read_where(path: Path, wanted) -> list[dict]:
    """``read_csv``'s rows (empty cells omitted, partial rows skipped) whose rounded
    ``t_ms`` passes ``wanted``."""
    with open(path, newline="", encoding="utf-8") as fh:
        cols = next(csv.reader(fh), [])
    if "t_ms" not in cols:
        return read_csv(path, omit_empty=True, skip_partial=True).rows
    i = cols.index("t_ms")
    return read_csv(path, omit_empty=True, skip_partial=True,
                    keep=lambda rec: rec[i] != "" and wanted(round(float(rec[i])))).rows


def _watch(run: SitlRun, kids: _Children, timeout_s: float, progress,
           stop: threading.Event, log=lambda line: None) -> bool:
    """Until the plant has simulated the duration, showing the bridge's progress and the
    plant's reasons for a stall (each once); whether ``stop`` ended the run (the plant
    then stopped with SIGINT: it closes its truth CSV)."""
    plant, bridge = kids.plant, kids.bridge
    deadline = time.monotonic() + timeout_s
    said: set[str] = set()
    while plant.poll() is None:
        for line in kids.plant_tail.lines():
            if _PLANT_REASONS.search(line) and line not in said:
                said.add(line)
                log(f"sitl: {line.strip()}")
        for line in kids.tail.lines():
            shown = progress_line(line, run.duration_s)
            if shown:
                progress(shown)
        if stop.is_set():
            stop_child(plant, sig=signal.SIGINT, wait_s=15.0)
            return True
        if bridge.poll() is not None:  # a dead bridge would stall a lockstep plant
            stop_child(plant, wait_s=15.0)
            raise SitlError(f"the bridge exited early with status {bridge.returncode}: "
                            f"{last_line(read_back(kids.bridge_err))}")
        if time.monotonic() > deadline:
            raise SitlError(f"the plant did not finish within {timeout_s:.0f} s")
        stop.wait(0.05)
    return stop.is_set()
