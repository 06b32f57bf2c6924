"""The bridge daemon: a MAVLink link, :class:`bridge.core.BridgeCore`, a tlog, a state log.

One control thread: wait on the link's socket until the next tick is due (at most
``TICK_S``), read and decode what arrived through :class:`bridge.link.Link` (at most
``POLL_FRAMES`` datagrams and ``POLL_S`` seconds per round), hand the vehicle's
messages to ``BridgeCore.handle``, then ``BridgeCore.tick``. The receive round yields
to the tick by time and by count, so the failsafe, the heartbeat and the keep-alive run
on schedule however fast input arrives. Files (tlog, state CSV, checkpoint) are written
by :class:`bridge.writer.BackgroundWriter`'s thread. The tlog holds every packet sent
and every received packet that passed the id and signature checks; the rest is counted.
"""

from __future__ import annotations

import contextlib
import gc
import math
import select
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from sim.config import Config, ConfigError
from sim.wire import calibration, signing
from sim.wire.codecs import Limits
from sim.wire.mav import mavlink
from sim.wire.tlog import TlogWriter

from . import checkpoint, gcs
from .core import BridgeCore, BridgeSettings, StepRecord
from .estimation import estimator_settings
from .gate import gate_settings
from .link import Link
from .output import CsvStream
from .writer import BackgroundWriter

TICK_S = 0.02       # the longest wait between two ticks of the core
POLL_FRAMES = 256   # datagrams (or stream chunks) read in one receive round …
POLL_S = 0.01       # … and the time it may take before the core ticks again
#: the vehicle's messages the core reads; the link decodes (and the tlog keeps) only these
WANTED = {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
          mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
          mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_DEBUG_VECT,
          # the vehicle supervisor's (bridge/vehicle.py): identity, GCS id, outputs, warnings
          mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_PARAM_VALUE,
          mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, mavlink.MAVLINK_MSG_ID_STATUSTEXT,
          # the vehicle's side of the mission protocol (bridge/gcs.py, sim/wire/mission.py)
          mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
          mavlink.MAVLINK_MSG_ID_MISSION_ITEM, mavlink.MAVLINK_MSG_ID_MISSION_ACK,
          mavlink.MAVLINK_MSG_ID_MISSION_CURRENT}
#: what a ground station sends the bridge's own component (bridge/gcs.py, bridge/params.py):
#: decoded from any sender, rate-limited per sender, signature-checked when signing is on
FROM_GCS = frozenset({
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mavlink.MAVLINK_MSG_ID_PARAM_SET, mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
    mavlink.MAVLINK_MSG_ID_COMMAND_INT})


def robustness_settings(sec) -> dict:
    """The BridgeSettings keywords read from ``[bridge]`` for the plausibility gate, the
    timeline-jump bound and divergence detection (units in the key names)."""
    d = BridgeSettings()
    return dict(
        gate=gate_settings(sec),
        future_jump_s=sec.number("future_jump_s", d.future_jump_s, positive=True),
        divergence_path_error_m=sec.number("divergence_path_error_m",
                                           d.divergence_path_error_m, positive=True),
        divergence_at_bound_s=sec.number("divergence_at_bound_s", d.divergence_at_bound_s,
                                         positive=True),
    )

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
            water_wait_s=sec.number("water_wait_s", d.water_wait_s, positive=True),
            origin=config.origin,
            limits=Limits(
                max_speed_m_s=sec.number("max_speed_m_s", Limits.max_speed_m_s, positive=True),
                max_position_m=sec.number("max_position_m", Limits.max_position_m,
                                          positive=True),
                max_yaw_rate_rad_s=math.radians(sec.number(
                    "max_yaw_rate_deg_s", math.degrees(Limits.max_yaw_rate_rad_s),
                    positive=True))),
            rc=config.rc,
            **robustness_settings(sec),
            observer=estimator_settings(config),
            calibration=calibration.read(sec.table("calibration", {}),
                                         config.scenario.model.tau_max),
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


def open_link(connect: str, settings: BridgeSettings) -> Link:
    """The bridge's link (:mod:`bridge.link`); raises ValueError with one line on failure."""
    from .urls import UrlError, parse

    try:
        parse(connect)  # the accepted forms, checked before anything is opened
    except UrlError as exc:
        raise ValueError(str(exc)) from None
    try:
        return Link(connect, source_system=settings.system_id,
                    source_component=settings.component_id,
                    vehicle=(settings.vehicle_system_id, settings.vehicle_component_id),
                    wanted=WANTED, debug_names={settings.water_velocity_name.encode()},
                    from_anyone=FROM_GCS)
    # OSError, ValueError, serial.SerialException, … depending on the kind of link: all
    # mean the same thing to the user.
    except Exception as exc:
        raise ValueError(f"cannot open link {connect!r}: {exc}") from None


def link_status(link: Link) -> str:
    """The link's figures for the status line: the vehicle's packets lost (from gaps in
    its sequence numbers), and what was dropped undecoded, by reason."""
    rx = link.rx
    line = f"dropped {rx.vehicle_lost} of {rx.vehicle_received + rx.vehicle_lost}"
    if rx.dropped:
        line += " (undecoded: " + ", ".join(
            f"{k} {v}" for k, v in sorted(rx.dropped.items(), key=lambda kv: str(kv[0]))) + ")"
    return line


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
    link = open_link(connect, settings)
    resources.callback(link.close)
    if signing_key is not None:
        signing.enable(link, signing_key)
    tlog = TlogWriter(tlog_path) if tlog_path else None
    states = CsvStream(state_csv, state_columns(names)) if state_csv else None

    def write_checkpoint(payload):
        rec, observer = payload
        try:
            checkpoint.save(checkpoint_path, rec.state, names, rec.t_us, observer=observer)
        except OSError as exc:
            log(f"could not write checkpoint {checkpoint_path}: {exc}")

    writer = BackgroundWriter(tlog=tlog, states=states, row=lambda rec: state_row(rec, names),
                              save_checkpoint=write_checkpoint if checkpoint_path else None,
                              log=log)
    resources.callback(writer.close)  # drains the queue, then closes tlog and CSV
    initial = sc.initial_controller_state
    observer_snap = None
    if checkpoint_path:
        try:
            initial, age, observer_snap = checkpoint.load_all(checkpoint_path, names)
            log(f"resumed from checkpoint {checkpoint_path} ({age:.1f} s old): gamma "
                f"{initial.gamma:.3f}, current ({initial.vc_hat[0]:+.3f}, "
                f"{initial.vc_hat[1]:+.3f}) m/s")
        except FileNotFoundError:
            log(f"no checkpoint at {checkpoint_path}: starting fresh")
        except checkpoint.CheckpointError as exc:
            log(f"{exc}: starting fresh")
    core = BridgeCore(sc.controller, initial, settings,
                      sc.model.tau_max, sc.control_rate_hz, log=log,
                      on_step=writer.step if states is not None else None)
    if observer_snap is not None and core.estimator is not None:
        core.estimator.restore(observer_snap)
    core = gcs.wrap(core, config, log)  # parameters, commands, missions (issue 13)
    core.link_status = lambda: link_status(link) + (
        f"; log queue dropped {writer.dropped}" if writer.dropped else "")
    core.wait_hint = link.hint
    log(f"connected to {connect}; encoder {settings.encoder}, velocity source "
        f"{settings.velocity_source}, position source {settings.position_source}"
        + ("; MAVLink 2 signing on" if signing_key is not None else ""))

    def send(msgs):
        for m in msgs:
            buf = link.send(m)
            writer.packet(buf)

    def save_checkpoint():
        rec = core.last_record
        if rec is not None:  # the observer's state is taken here, on the control thread
            writer.checkpoint((rec, core.estimator.snapshot()
                               if core.estimator is not None else None))

    t_end = None if duration_s is None else time.monotonic() + duration_s
    next_checkpoint = time.monotonic() + checkpoint_period_s
    fd = link.fileno()
    # Latency: the writer thread hands the interpreter back within 0.5 ms (not 5 ms) when
    # the control thread wakes, and the start-up objects leave the collector's scans.
    switch = sys.getswitchinterval()
    sys.setswitchinterval(5e-4)
    resources.callback(sys.setswitchinterval, switch)
    gc.freeze()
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
                ready, _, _ = select.select([fd], [], [], TICK_S)
            except (OSError, ValueError):
                ready = [True]
            if not ready:
                continue
            try:
                msgs = link.poll(POLL_FRAMES, POLL_S)
            except (OSError, ConnectionError) as exc:
                core.counters.rejected["link_error"] += 1
                log(f"link error: {exc}")
                stop.wait(0.05)
                continue
            core.counters.foreign = link.rx.foreign_count
            for msg in msgs:
                if msg.get_type() != "BAD_DATA":
                    writer.packet(msg.get_msgbuf())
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
