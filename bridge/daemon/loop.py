"""The bridge daemon: a MAVLink link, :class:`bridge.core.bridge.BridgeCore`, a tlog, a state log.

One control thread: wait on the link's socket until the next tick is due (at most
``TICK_S`` after the last; after an idle wait it ticks at most every ``TICK_MIN_S``, after
input only once ``TICK_S`` has passed), read and decode what arrived through
:class:`bridge.daemon.link.Link` (at most ``POLL_FRAMES`` datagrams and ``POLL_S``
seconds per round), hand them to the GCS front end
(:class:`bridge.gcs.frontend.GcsFrontEnd`, which passes the vehicle's on to
``BridgeCore.handle``), then tick it (``BridgeCore.tick`` inside). The receive round
yields to the tick by time and by count, so the failsafe, the heartbeat and the
keep-alive run on schedule however fast input arrives. Files (tlog, state CSV, checkpoint)
are written by :class:`bridge.daemon.writer.BackgroundWriter`'s thread. The tlog holds
every packet sent and every received packet that passed the id and signature checks; the
rest is counted.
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
from typing import NamedTuple

from bridge.core.bridge import FROM_GCS, WANTED, BridgeCore, BridgeSettings, StepRecord
from bridge.core.settings import bridge_settings, robustness_settings  # noqa: F401  (their old home)
from bridge.daemon import checkpoint
from bridge.daemon.link import Link
from bridge.daemon.writer import BackgroundWriter
from bridge.gcs import frontend as gcs
from controller.interface import Estimates
from controller.registry import adaptive_fields
from controller.registry import build as build_controller
from sim.config import Config, ConfigError
from sim.output import CsvStream
from sim.wire import signing
from sim.wire.tlog import TlogWriter

TICK_S = 0.02       # the longest wait between two ticks of the core
POLL_FRAMES = 256   # datagrams (or stream chunks) read in one receive round …
POLL_S = 0.01       # … and the time it may take before the core ticks again
TICK_MIN_S = 0.001  # the shortest time between two ticks (failsafe, heartbeat, keep-alive)


def state_columns(unknown_names, controller=None) -> tuple[str, ...]:
    """The --state-csv columns: t_ms, the controller's named state fields (the adaptive
    controller's when ``controller`` is None), then τ, saturation and errors."""
    fields = (adaptive_fields(unknown_names) if controller is None
              else controller.state_fields)
    return ("t_ms", *(f.name for f in fields),
            "tau_u", "tau_v", "tau_r", "tau_u_unsat", "tau_v_unsat", "tau_r_unsat",
            "sat_u", "sat_v", "sat_r", "pos_err", "heading_err", "zeta", "adapted")


def state_row(rec: StepRecord, unknown_names, controller=None) -> dict:
    st = rec.state
    if controller is None:
        fields, vals = adaptive_fields(unknown_names), st.as_tuple()
    else:
        fields, vals = controller.state_fields, controller.flatten(st)
    row = {"t_ms": rec.t_ms, **dict(zip((f.name for f in fields), vals, strict=True)),
           "tau_u": rec.tau[0], "tau_v": rec.tau[1], "tau_r": rec.tau[2],
           "tau_u_unsat": rec.tau_unsaturated[0], "tau_v_unsat": rec.tau_unsaturated[1],
           "tau_r_unsat": rec.tau_unsaturated[2],
           "sat_u": int(rec.saturated[0]), "sat_v": int(rec.saturated[1]),
           "sat_r": int(rec.saturated[2]), "pos_err": rec.pos_err_m,
           "heading_err": rec.heading_err_rad, "zeta": rec.zeta, "adapted": int(rec.adapted)}
    return row


def open_link(connect: str, settings: BridgeSettings) -> Link:
    """The bridge's link (:mod:`bridge.daemon.link`); raises ValueError with one line on failure."""
    from sim.wire.urls import UrlError, parse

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
        sc = config.scenario
        ctrl = build_controller(sc.controller_type, sc)  # controller/registry.py
        link = open_link(connect, settings)
        resources.callback(link.close)
        if signing_key is not None:
            signing.enable(link, signing_key)
        resumed = _resume(ctrl, sc.model.unknown_names, checkpoint_path, log)
        # a resumed run continues its state CSV (the tlog is always appended to)
        writer = _open_writer(ctrl, sc.model.unknown_names, tlog_path=tlog_path,
                              state_csv=state_csv, checkpoint_path=checkpoint_path, log=log,
                              append=resumed.age_s is not None)
        resources.callback(writer.close)  # drains the queue, then closes tlog and CSV
        core = build_core(ctrl, config, settings, resumed=resumed, log=log,
                          on_step=writer.step if state_csv else None)
        front = gcs.wrap(core, config, log)  # parameters, commands, missions (issue 13)
        core.link_status = lambda: link_status(link) + (
            f"; log queue dropped {writer.dropped}" if writer.dropped else "")
        core.wait_hint = link.hint
        log(f"connected to {connect}; encoder {settings.encoder}, velocity source "
            f"{settings.velocity_source}, position source {settings.position_source}"
            + ("; MAVLink 2 signing on" if signing_key is not None else ""))
        return _serve(link=link, writer=writer, core=core, front=front, stop=stop, log=log,
                      duration_s=duration_s, checkpoint_period_s=checkpoint_period_s,
                      resources=resources)


def _open_writer(ctrl, names, *, tlog_path: str | None, state_csv: str | None,
                 checkpoint_path: str | None, log, append: bool = False) -> BackgroundWriter:
    """The writer thread for the tlog, the state CSV and the checkpoint (each optional);
    ``append``: continue the state CSV of the run this one resumes."""
    tlog = TlogWriter(tlog_path) if tlog_path else None
    states = (CsvStream(state_csv, state_columns(names, ctrl), append=append)
              if state_csv else None)
    if states is not None and states.appended:
        log(f"state CSV {state_csv}: continued (the resumed run's rows kept)")

    def write_checkpoint(payload):
        rec, observer, own = payload
        try:
            checkpoint.save(checkpoint_path, rec.state, names, rec.t_us, observer=observer,
                            controller=ctrl, bridge=own)
        except OSError as exc:
            log(f"could not write checkpoint {checkpoint_path}: {exc}")

    return BackgroundWriter(tlog=tlog, states=states,
                            row=lambda rec: state_row(rec, names, ctrl),
                            save_checkpoint=write_checkpoint if checkpoint_path else None,
                            log=log)


def build_core(ctrl, config: Config, settings: BridgeSettings, *,
               checkpoint_path: str | None = None, resumed: Resume | None = None,
               log=lambda line: None, on_step=None) -> BridgeCore:
    """The daemon's :class:`BridgeCore` for controller ``ctrl``: fresh, or resumed from the
    checkpoint at ``checkpoint_path`` if there is a usable one (the controller's state, the
    observer's, and the core's own part, :func:`checkpoint.restore`), or from ``resumed``
    (:func:`_resume`'s, already read). A resumed core says so to the vehicle's ground
    stations (a STATUSTEXT once the vehicle is heard)."""
    sc = config.scenario
    if resumed is None:
        resumed = _resume(ctrl, sc.model.unknown_names, checkpoint_path, log)
    initial, observer_snap, own, age = resumed
    x0 = sc.initial_controller_state
    core = BridgeCore(ctrl, initial, settings, sc.model.tau_max, sc.control_rate_hz, log=log,
                      on_step=on_step, prior=Estimates(x0.vc_hat, x0.phi_hat))
    if observer_snap is not None and core.estimator is not None:
        core.estimator.restore(observer_snap)
    checkpoint.restore(core, own, log)  # the origin, the quantiser's residual, the last step
    if age is not None:
        core.st.announcements.append(f"vesselguide: resumed, checkpoint {age:.1f} s old")
    return core


def save_checkpoint(path: str, core: BridgeCore, ctrl, names) -> bool:
    """Write ``core``'s checkpoint now, on this thread (what the writer thread does with
    :func:`checkpoint_payload`); False before the first step."""
    payload = checkpoint_payload(core)
    if payload is None:
        return False
    rec, observer, own = payload
    checkpoint.save(path, rec.state, names, rec.t_us, observer=observer, controller=ctrl,
                    bridge=own)
    return True


def checkpoint_payload(core: BridgeCore):
    """(last record, observer snapshot or None, the core's own part), taken on the control
    thread between two steps; None before the first step."""
    rec = core.last_record
    if rec is None:
        return None
    return (rec, core.estimator.snapshot() if core.estimator is not None else None,
            checkpoint.capture(core))


class Resume(NamedTuple):
    """The start of a run: the controller state, the observer's snapshot, the core's own
    part of the checkpoint, and the checkpoint's age [s] (None: started fresh)."""

    state: object
    observer: object
    own: dict
    age_s: float | None


def _resume(ctrl, names, checkpoint_path: str | None, log) -> Resume:
    """The controller's initial state, the observer's snapshot and the core's own part
    (:func:`checkpoint.capture`): from the checkpoint if there is a usable one (said in one
    line either way), else fresh."""
    initial = ctrl.initial_state()
    if not checkpoint_path:
        return Resume(initial, None, {}, None)
    try:
        initial, age, observer_snap, own = checkpoint.load_full(checkpoint_path, names, ctrl)
    except FileNotFoundError:
        log(f"no checkpoint at {checkpoint_path}: starting fresh")
        return Resume(initial, None, {}, None)
    except checkpoint.CheckpointError as exc:
        log(f"{exc}: starting fresh")
        return Resume(initial, None, {}, None)
    est = ctrl.estimates(initial)
    log(f"resumed from checkpoint {checkpoint_path} ({age:.1f} s old): gamma "
        f"{initial.gamma:.3f}" + (f", current ({est.vc_hat[0]:+.3f}, "
                                  f"{est.vc_hat[1]:+.3f}) m/s" if est else ""))
    return Resume(initial, observer_snap, own, age)


def _serve(*, link: Link, writer: BackgroundWriter, core: BridgeCore, front, stop, log,
           duration_s: float | None, checkpoint_period_s: float, resources) -> int:
    """The control thread's loop until ``stop`` or ``duration_s``; then the last checkpoint,
    the zero setpoints and the closing status line."""

    def send(msgs):
        if msgs:
            with link.batch():  # one datagram for what one tick or one round sends
                for m in msgs:
                    writer.packet(link.send(m))

    def save_checkpoint():
        payload = checkpoint_payload(core)  # taken here, on the control thread
        if payload is not None:
            writer.checkpoint(payload)

    t_end = None if duration_s is None else time.monotonic() + duration_s
    next_checkpoint = time.monotonic() + checkpoint_period_s
    last_tick = -math.inf
    woke_on_input = False  # the last wait ended with input (a round was handled)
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
            # The tick: after an idle wait (at most every TICK_MIN_S), and after input only
            # once TICK_S has passed since the last one, so that it runs in the gaps
            # between states, not between the datagrams of one state (where it delayed
            # the setpoint), nor on each of a lockstep peer's 20 000 wake-ups a second; the
            # wait below ends by TICK_S after the last tick, so it still runs at least
            # every TICK_S however fast input comes
            if now - last_tick >= (TICK_S if woke_on_input else TICK_MIN_S):
                send(front.tick(now))
                last_tick = now
            writer.idle()  # the writer may run while this thread waits …
            try:
                ready, _, _ = select.select([fd], [], [],
                                            max(0.0, last_tick + TICK_S - time.monotonic()))
            except (OSError, ValueError):
                ready = [True]
            writer.busy()  # … and waits between its items while this one works
            woke_on_input = bool(ready)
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
            with link.batch():  # what the round's messages answer leaves in one datagram
                for msg in msgs:
                    if msg.get_type() != "BAD_DATA":
                        writer.packet(msg.get_msgbuf())
                    send(front.handle(msg, time.monotonic()))
    finally:
        save_checkpoint()
        try:
            send(front.shutdown(time.monotonic()))
        except OSError as exc:
            log(f"could not send the final zero setpoints: {exc}")
        log("stopped: " + front.status_line(time.monotonic())
            + f"; {core.counters.steps} steps, {core.counters.setpoints_sent} setpoints, "
              f"{core.counters.stale_events} stale events, {core.counters.reboots} reboots")
    return 0


__all__ = ["bridge_settings", "build_core", "run_bridge", "save_checkpoint", "state_columns",
           "state_row", "ConfigError"]
