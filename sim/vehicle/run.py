"""The plant's entry point: settings, the link, the READY line, the run, the exit code.

Exit codes: 0 at the end of the run or when ``stop`` is set; 1 when no peer speaks
within ``connect_timeout_s`` or the truth CSV cannot be written; 2 for bad settings or a
link that cannot be opened (each reported as one ``log`` line).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable

from sim.config import Config, ConfigError
from sim.plant_config import plant_settings
from sim.wire import signing
from sim.wire.mav import mavutil

from .endpoint import Endpoint, bound_address, speaks_first
from .telemetry import heartbeat
from .timemodes import TimeMode, run_lockstep, run_realtime
from .truth import TruthWriter


def _print_ready(line: str) -> None:
    print(line, flush=True)


def _log_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run_plant(*, config: Config, listen: str, time_mode: str = TimeMode.LOCKSTEP,
              speedup: float = 1.0, duration_s: float | None = None,
              truth_csv: str | None = None, ready: Callable[[str], None] = _print_ready,
              log: Callable[[str], None] = _log_stderr,
              stop: threading.Event | None = None, signing_key: bytes | None = None) -> int:
    """Run the plant as a MAVLink vehicle on ``listen`` until ``duration_s`` of sim time.

    ``listen`` is a pymavlink connection string (``udpin:127.0.0.1:0`` lets the OS pick
    the port; ``udpout:HOST:PORT`` points the vehicle at a ground station, which it then
    sends its heartbeat to at once); once open, ``ready("READY host:port")`` tells the
    caller where the plant can be reached. Returns the exit code (module docstring).
    With ``signing_key`` (32 bytes, see ``sim.wire.signing``) everything sent is signed
    and unsigned or badly signed packets are rejected (``bad_signature``).
    """
    try:
        settings = plant_settings(config)
        mode = TimeMode(time_mode)
        duration = config.scenario.duration_s if duration_s is None else float(duration_s)
        if not (math.isfinite(duration) and duration > 0.0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration}")
        if not (math.isfinite(speedup) and speedup > 0.0):
            raise ValueError(f"speedup must be a positive number, got {speedup}")
    except ConfigError as exc:
        log(str(exc))
        return 2
    except ValueError as exc:
        log(f"plant: {exc}")
        return 2
    stop = stop if stop is not None else threading.Event()
    try:
        truth = TruthWriter(truth_csv, config.scenario.plant) if truth_csv else None
    except OSError as exc:
        log(f"plant: cannot write {truth_csv}: {exc.strerror or exc}")
        return 1
    try:
        try:
            conn = mavutil.mavlink_connection(listen, source_system=settings.system_id,
                                              source_component=settings.component_id)
        # mavutil raises OSError, ValueError, serial.SerialException, … depending on the
        # kind of link; to the user each means "fix --listen": usage error, status 2
        except Exception as exc:
            log(f"plant: cannot open link {listen!r}: {exc}")
            return 2
        try:
            if signing_key is not None:
                signing.enable(conn, signing_key)
            if speaks_first(conn) and settings.heartbeat_hz > 0.0:
                conn.mav.send(heartbeat())  # binds a udpout socket: READY names its port
            ready(f"READY {bound_address(conn)}")
            endpoint = Endpoint(conn, config, settings, truth, log, stop)
            if not endpoint.wait_for_peer():
                if stop.is_set():
                    return 0
                bad = endpoint.counters.rejected["bad_signature"]
                if bad:
                    log(f"plant: no valid message on {listen} within "
                        f"{settings.connect_timeout_s:g} s: {bad} packets with a bad "
                        "signature (a different signing key, or none); giving up")
                else:
                    log(f"plant: no message on {listen} within "
                        f"{settings.connect_timeout_s:g} s; giving up")
                return 1
            wall0 = time.monotonic()
            if mode is TimeMode.LOCKSTEP:
                run_lockstep(endpoint, duration)
            else:
                run_realtime(endpoint, duration, speedup)
            wall = time.monotonic() - wall0
            c = endpoint.counters
            pace = (f"{endpoint.steps / wall:.0f} steps/s" if wall > 0 else "")
            lag = f", worst lag {c.max_lag_s:.3f} s" if mode is TimeMode.REALTIME else ""
            log(f"plant: {mode.value} {'stopped' if stop.is_set() else 'finished'} at "
                f"t={endpoint.t_s:.3f} s after {endpoint.steps} steps in {wall:.2f} s wall "
                f"({pace}{lag}); {c.summary()}")
            return 0
        finally:
            conn.close()
    finally:
        if truth is not None:
            truth.close()
