"""The bridge daemon: a MAVLink link, :class:`bridge.core.BridgeCore`, a tlog, a state log.

Single-threaded: ``select`` on the link with a short timeout, drain what arrived
through ``BridgeCore.handle``, then ``BridgeCore.tick``. Every packet received from
the link and every packet sent is appended to the tlog.
"""

from __future__ import annotations

import contextlib
import math
import select
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from . import checkpoint, gcs, signing
from .codecs import Limits
from .config import Config, ConfigError
from .core import BridgeCore, BridgeSettings, StepRecord
from .mav import mavutil
from .output import CsvStream
from .tlog import TlogWriter


def bridge_settings(config: Config, **overrides) -> BridgeSettings:
    """[bridge] of the scenario file, validated; keyword overrides (from the command
    line) win over the file. Raises ConfigError."""
    sec = config.section("bridge")
    d = BridgeSettings()
    try:
        s = BridgeSettings(
            encoder=_choice(sec, "encoder", d.encoder),
            velocity_source=_choice(sec, "velocity_source", d.velocity_source),
            position_source=_choice(sec, "position_source", d.position_source),
            vehicle_system_id=sec.integer("vehicle_system_id", 1, minimum=1, maximum=255),
            vehicle_component_id=sec.integer("vehicle_component_id", 1, minimum=0, maximum=255),
            system_id=sec.integer("system_id", 1, minimum=1, maximum=255),
            component_id=sec.integer("component_id", d.component_id, minimum=1, maximum=255),
            telemetry_timeout_s=sec.number("telemetry_timeout_s", d.telemetry_timeout_s,
                                           positive=True),
            max_skew_s=sec.number("max_skew_s", d.max_skew_s, non_negative=True),
            max_gap_s=sec.number("max_gap_s", d.max_gap_s, positive=True),
            keepalive_s=sec.number("keepalive_s", d.keepalive_s, positive=True),
            status_period_s=sec.number("status_period_s", d.status_period_s, positive=True),
            report_hz=sec.number("report_hz", d.report_hz, positive=True),
            water_velocity_name=sec.string("water_velocity_name", d.water_velocity_name),
            origin=config.origin,
            limits=Limits(
                max_speed_m_s=sec.number("max_speed_m_s", Limits.max_speed_m_s, positive=True),
                max_position_m=sec.number("max_position_m", Limits.max_position_m,
                                          positive=True),
                max_yaw_rate_rad_s=math.radians(sec.number(
                    "max_yaw_rate_deg_s", math.degrees(Limits.max_yaw_rate_rad_s),
                    positive=True))),
            rc=config.rc,
        )
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None
    sec.finish()
    if len(s.water_velocity_name.encode()) > 10:
        raise sec.fail("water_velocity_name", "DEBUG_VECT names have at most 10 characters")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return replace(s, **overrides)


def _choice(sec, key, default):
    enum = type(default)
    return enum(sec.string(key, default.value, tuple(e.value for e in enum)))


def state_columns(unknown_names) -> tuple[str, ...]:
    return ("t_ms", "gamma", "gamma_dot", "vc_hat_n", "vc_hat_e",
            *(f"phi_hat_{n}" for n in unknown_names), "xi_u", "xi_v", "xi_r",
            "chi_u", "chi_v", "chi_r",
            "tau_u", "tau_v", "tau_r", "tau_u_unsat", "tau_v_unsat", "tau_r_unsat",
            "sat_u", "sat_v", "sat_r", "pos_err", "heading_err", "zeta", "adapted")


def state_row(rec: StepRecord, unknown_names) -> dict:
    st = rec.state
    row = {"t_ms": rec.t_ms, "gamma": st.gamma, "gamma_dot": st.gamma_dot,
           "vc_hat_n": st.vc_hat[0], "vc_hat_e": st.vc_hat[1],
           "tau_u": rec.tau[0], "tau_v": rec.tau[1], "tau_r": rec.tau[2],
           "tau_u_unsat": rec.tau_unsaturated[0], "tau_v_unsat": rec.tau_unsaturated[1],
           "tau_r_unsat": rec.tau_unsaturated[2],
           "sat_u": int(rec.saturated[0]), "sat_v": int(rec.saturated[1]),
           "sat_r": int(rec.saturated[2]), "pos_err": rec.pos_err_m,
           "heading_err": rec.heading_err_rad, "zeta": rec.zeta, "adapted": int(rec.adapted)}
    for n, v in zip(unknown_names, st.phi_hat, strict=True):
        row[f"phi_hat_{n}"] = v
    row["xi_u"], row["xi_v"], row["xi_r"] = st.xi
    row["chi_u"], row["chi_v"], row["chi_r"] = st.chi
    return row


def open_link(connect: str, settings: BridgeSettings):
    """A pymavlink connection; raises ConfigError-like ValueError with one line on failure."""
    try:
        return mavutil.mavlink_connection(connect, source_system=settings.system_id,
                                          source_component=settings.component_id,
                                          autoreconnect=True, retries=0)
    # mavutil raises OSError, ValueError, serial.SerialException, … depending on the
    # kind of link: all mean the same thing to the user.
    except Exception as exc:
        raise ValueError(f"cannot open link {connect!r}: {exc}") from None


def run_bridge(*, config: Config, connect: str, settings: BridgeSettings,
               tlog_path: str | None = None, state_csv: str | None = None,
               signing_key: bytes | None = None, checkpoint_path: str | None = None,
               checkpoint_period_s: float = 1.0,
               duration_s: float | None = None, stop: threading.Event | None = None,
               log: Callable[[str], None] | None = None) -> int:
    """Run until ``stop`` is set (SIGINT/SIGTERM in the command line) or ``duration_s``
    of wall time has passed. Returns the exit status (0 on a clean stop)."""
    log = log or (lambda line: print(f"vesselguide bridge: {line}", file=sys.stderr,
                                     flush=True))
    stop = stop or threading.Event()
    with contextlib.ExitStack() as resources:  # closed in reverse, whatever happens
        return _run(config, connect, settings, tlog_path, state_csv, signing_key,
                    checkpoint_path, checkpoint_period_s, duration_s, stop, log, resources)


def _run(config, connect, settings, tlog_path, state_csv, signing_key, checkpoint_path,
         checkpoint_period_s, duration_s, stop, log, resources) -> int:
    sc = config.scenario
    names = sc.model.unknown_names
    conn = open_link(connect, settings)
    resources.callback(conn.close)
    if signing_key is not None:
        signing.enable(conn, signing_key)
    tlog = TlogWriter(tlog_path) if tlog_path else None
    if tlog is not None:
        resources.callback(tlog.close)
    states = CsvStream(state_csv, state_columns(names)) if state_csv else None
    if states is not None:
        resources.callback(states.close)
    on_step = (lambda rec: states.write(state_row(rec, names))) if states else None
    initial = sc.initial_controller_state
    if checkpoint_path:
        try:
            initial, age = checkpoint.load(checkpoint_path, names)
            log(f"resumed from checkpoint {checkpoint_path} ({age:.1f} s old): gamma "
                f"{initial.gamma:.3f}, current ({initial.vc_hat[0]:+.3f}, "
                f"{initial.vc_hat[1]:+.3f}) m/s")
        except FileNotFoundError:
            log(f"no checkpoint at {checkpoint_path}: starting fresh")
        except checkpoint.CheckpointError as exc:
            log(f"{exc}: starting fresh")
    core = BridgeCore(sc.controller, initial, settings,
                      sc.model.tau_max, sc.control_rate_hz, log=log, on_step=on_step)
    core = gcs.wrap(core, config, log)  # parameters, commands, missions (issue 13)
    # packets lost, as pymavlink infers from gaps in each sender's sequence numbers
    core.link_status = lambda: f"dropped {conn.mav_loss} of {conn.mav_count + conn.mav_loss}"
    log(f"connected to {connect}; encoder {settings.encoder}, velocity source "
        f"{settings.velocity_source}, position source {settings.position_source}"
        + ("; MAVLink 2 signing on" if signing_key is not None else ""))

    def send(msgs):
        for m in msgs:
            conn.mav.send(m)
            if tlog is not None:
                tlog.write(m.get_msgbuf())

    def save_checkpoint():
        rec = core.last_record
        if checkpoint_path and rec is not None:
            try:
                checkpoint.save(checkpoint_path, rec.state, names, rec.t_us)
            except OSError as exc:
                log(f"could not write checkpoint {checkpoint_path}: {exc}")

    t_end = None if duration_s is None else time.monotonic() + duration_s
    next_checkpoint = time.monotonic() + checkpoint_period_s
    try:
        while not stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            if now >= next_checkpoint:
                save_checkpoint()
                next_checkpoint = now + checkpoint_period_s
            send(core.tick(now))
            try:
                ready, _, _ = select.select([conn.fd], [], [], 0.02)
            except (OSError, ValueError):
                ready = [True]
            if not ready:
                continue
            while True:
                try:
                    msg = conn.recv_msg()
                except (OSError, ConnectionError) as exc:
                    core.counters.rejected["link_error"] += 1
                    log(f"link error: {exc}")
                    time.sleep(0.05)
                    break
                if msg is None:
                    break
                if tlog is not None and msg.get_type() != "BAD_DATA":
                    tlog.write(msg.get_msgbuf())
                send(core.handle(msg, time.monotonic()))
    finally:
        save_checkpoint()
        try:
            send(core.shutdown(time.monotonic()))
        except OSError as exc:
            log(f"could not send the final zero setpoints: {exc}")
        log("stopped: " + core.status_line(time.monotonic())
            + f"; {core.counters.steps} steps, {core.counters.setpoints_sent} setpoints, "
              f"{core.counters.stale_events} stale events, {core.counters.reboots} reboots")
    return 0


__all__ = ["bridge_settings", "run_bridge", "state_columns", "state_row", "ConfigError"]
