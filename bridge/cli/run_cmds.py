"""The run commands: ``sim`` (in process), ``bridge`` (the daemon), ``plant`` (the bundled
vessel as a MAVLink vehicle), ``sitl`` (plant or ArduPilot firmware and the bridge as
processes).

:func:`add_parsers` adds their subparsers in that order; each ``_cmd_*`` turns the parsed
arguments into one keyword-only ``run_*`` call and its outputs.
"""

from __future__ import annotations

import math
import sys

from bridge.cli.options import (
    bridge_options,
    controller_option,
    deprecated_option,
    params_file_option,
    path_from_option,
    positive_float,
    run_output_options,
    set_option,
    settings_from_args,
    signing_option,
    sim_duration_option,
    time_options,
    vehicle_options,
)
from bridge.cli.report_cmds import maybe_report
from bridge.cli.runs import UsageError, load_config, run_sim
from sim import config as config_mod
from sim.output import human_summary, write_csv, write_json


def add_parsers(sub) -> None:
    """Add ``sim``, ``bridge``, ``plant`` and ``sitl`` to the CLI's subparsers."""
    _add_sim(sub)
    _add_bridge(sub)
    _add_plant(sub)
    _add_sitl(sub)


def _add_sim(sub) -> None:
    s = sub.add_parser(
        "sim", help="run a scenario in process (no MAVLink) and write its CSV and summary",
        description="Run the closed loop of a scenario file in process: plant (8) and the "
                    "adaptive controller (15, 21, 24), or another of --controller. Prints a "
                    "summary; writes run.csv (one row per --sample-period) and summary.json "
                    "(the same columns and keys for every controller).",
    )
    s.add_argument("config", help="scenario file (TOML), e.g. configs/paper.toml")
    sim_duration_option(s)
    s.add_argument("--mode", choices=("continuous", "sampled"), default="sampled",
                   help="continuous: plant+controller by solve_ivp (reference); sampled: "
                        "plant RK4 at plant_rate_hz, controller at rate_hz with zero-order "
                        "hold (default)")
    s.add_argument("--velocity-source", choices=("water", "ground", "observer"),
                   help="sampled mode through the simulated sensors ([plant] noise, gnss_hz, "
                        "gnss_latency_s, seed; quantised like GLOBAL_POSITION_INT with "
                        "[bridge] position_source = global), the controller's nu_r from "
                        "this source as in the bridge; without it the controller sees the "
                        "plant's exact state")
    controller_option(s)
    run_output_options(s, "run.csv", "summary.json")
    set_option(s)
    path_from_option(s, mission=False)
    s.set_defaults(func=_cmd_sim)


def _add_bridge(sub) -> None:
    b = sub.add_parser(
        "bridge", help="run the bridge daemon against a vehicle's MAVLink endpoint",
        description="Read telemetry from the vehicle, run the controller (adaptive unless "
                    "--controller or [controller] type say otherwise) on each fresh state, "
                    "send force/torque setpoints. Stops on SIGINT/SIGTERM (zero thrust "
                    "sent, logs closed, exit 0).",
    )
    b.add_argument("config", help="scenario file (TOML): vessel, path, gains, [bridge] settings")
    b.add_argument("--connect", required=True, metavar="URL",
                   help="the vehicle's endpoint: udpout:HOST:PORT (e.g. udpout:127.0.0.1:14550)"
                        ", udpin:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, "
                        "or a serial device DEVICE[,BAUD] (e.g. /dev/ttyUSB0,57600; default "
                        "115200 baud; pyserial, a dependency, opens it)")
    bridge_options(b)
    vehicle_options(b)
    b.add_argument("--log", metavar="TLOG",
                   help="append to this tlog every packet sent and every received packet "
                        "that passed the id, CRC and signature checks (the rest is counted); "
                        "default: none (sitl, which writes its outputs by default, logs to "
                        "run.tlog). On a vehicle, always give one: replay and report read it")
    b.add_argument("--out", dest="state_csv", metavar="CSV",
                   help="the run CSV: the controller state of every step, full precision "
                        "(default: none)")
    deprecated_option(b, "--state-csv", "--out CSV", "state_csv",
                      " (--out is the run CSV in every command)", metavar="CSV")
    b.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop after S seconds of WALL-CLOCK time (unlike sim, sitl and plant, "
                        "whose --duration is simulated time; default: run until signalled)")
    b.add_argument("--checkpoint", metavar="JSON",
                   help="save the controller state (gamma, current and damping estimates) "
                        "here every --checkpoint-period s, atomically, and resume from it "
                        "on start")
    b.add_argument("--checkpoint-period", type=positive_float, default=1.0, metavar="S",
                   help="default: 1 s")
    signing_option(b)
    set_option(b)
    path_from_option(b)
    params_file_option(b)
    controller_option(b)
    b.set_defaults(func=_cmd_bridge)


def _add_plant(sub) -> None:
    pl = sub.add_parser(
        "plant", help="run the bundled software vessel as a MAVLink vehicle",
        description="Integrate the vessel of a scenario (dynamics (8), current) and speak "
                    "MAVLink like a vehicle: telemetry out, force/torque setpoints in.",
    )
    pl.add_argument("config", help="scenario file (TOML)")
    pl.add_argument("--listen", metavar="URL",
                    help="pymavlink connection string, e.g. udpin:127.0.0.1:0 (port 0: any "
                         "free port; the bound address is printed as READY host:port), or "
                         "udpout:HOST:PORT to point the vehicle at a listening ground station "
                         "(it sends its heartbeat at once). Setpoints count only from the "
                         "GCS system id, [plant] gcs_system_id (255)")
    pl.add_argument("--ardupilot-json", metavar="[HOST:]PORT",
                    help="instead of --listen: be ArduPilot SITL's JSON physics (the firmware "
                         "started with --model JSON sends its servo outputs to UDP 9002 + "
                         "10 N), lockstep; PWM to thrust through [thrusters] (default: four "
                         "vectored thrusters sized for the paper's example)")
    pl.add_argument("--release-at", type=float, default=0.0, metavar="S",
                    help="with --ardupilot-json: the run starts at S s of the firmware's time "
                         "(default 0); before, the vessel drifts with the current, thrust "
                         "ignored, reaching the configured initial state at S (the firmware's "
                         "EKF needs about 40 s for a GPS fix: arm it after S)")
    pl.add_argument("--keep-on-restart", action="store_true",
                    help="with --ardupilot-json: when the firmware restarts (its frame count "
                         "goes back: a reboot, a crash) the vessel keeps its state and the run "
                         "its clock, as a real vessel would; default: the plant restarts too")
    time_options(pl)
    sim_duration_option(pl)
    pl.add_argument("--truth", metavar="CSV", help="write the true state every control step")
    signing_option(pl)
    set_option(pl)
    pl.set_defaults(func=_cmd_plant)


def _add_sitl(sub) -> None:
    st = sub.add_parser(
        "sitl", help="plant and bridge as separate processes over loopback UDP",
        description="Start the bundled plant and the bridge on loopback (free ports), run for "
                    "the simulated duration, stop both, and write the same CSV and summary as "
                    "`sim` (from the plant's truth), plus the tlog. With --autopilot ardusub: "
                    "real ArduSub SITL firmware and its own vehicle model instead of the "
                    "plant, the bridge arming it in MANUAL, the truth from the simulator's "
                    "SIM_STATE.",
    )
    st.add_argument("config", help="scenario file (TOML)")
    sim_duration_option(st)
    bridge_options(st)
    time_options(st)
    st.add_argument("--log", metavar="TLOG", default="run.tlog", help="default: run.tlog")
    run_output_options(st, "run.csv", "summary.json")
    signing_option(st)
    st.add_argument("--work-dir", metavar="DIR",
                    help="keep the processes' logs and CSVs here (default: a temporary dir)")
    st.add_argument("--autopilot", choices=("ardusub", "ardurover"),
                    help="fly real ArduPilot SITL firmware instead of the bundled plant: "
                         "ardusub works (docs/ardupilot.md); ardurover is refused until "
                         "issue 20 makes it a vehicle (--speedup is then the firmware's: "
                         "simulated seconds per wall second, default 1; 5 keeps the bridge's "
                         "latency small)")
    st.add_argument("--ardupilot-dir", metavar="DIR",
                    help="folder with bin/ardusub, bin/ardurover and params/ (default: "
                         "$VESSELGUIDE_ARDUPILOT_DIR or ../shared/ardupilot-sitl)")
    st.add_argument("--physics", choices=("builtin", "bundled"), default="builtin",
                    help="with --autopilot: the firmware's own vehicle model (builtin; truth "
                         "from its SIM_STATE) or the bundled plant as its JSON physics "
                         "(bundled: --model JSON, `plant --ardupilot-json`, [thrusters])")
    set_option(st)
    path_from_option(st)
    params_file_option(st)
    controller_option(st, ("autopilot",),
                      "; autopilot (with --autopilot ardurover): the firmware's own "
                      "navigation flies the path as its mission in AUTO, vesselguide only "
                      "records (bridge/sitl/stock.py)")
    st.set_defaults(func=_cmd_sitl)


def _cmd_sim(args) -> int:
    cols, rows, summary = run_sim(config_path=args.config, mode=args.mode,
                                  duration_s=args.duration, sample_period_s=args.sample_period,
                                  velocity_source=args.velocity_source, overrides=args.set,
                                  controller=args.controller)
    write_csv(args.out, cols, rows)
    write_json(args.summary, summary)
    print(human_summary(summary))
    print(f"wrote {args.out} ({len(rows)} rows) and {args.summary}")
    maybe_report(args.report, rows, cols, summary,
                 load_config(args.config, args.set, args.controller),
                 "vesselguide sim")
    return 0


def _signing_key(args) -> bytes | None:
    if not getattr(args, "signing_key", None):
        return None
    from sim.wire.signing import KeyError_, load_key
    try:
        return load_key(args.signing_key)
    except KeyError_ as exc:
        raise UsageError(str(exc)) from None


def _stop_on_signals():
    """A threading.Event set by SIGINT/SIGTERM (the loops check it and stop cleanly)."""
    import signal
    import threading

    stop = threading.Event()

    def handler(signum, frame):
        stop.signum = signum  # which one, for the exit status (128 + signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def _check_url(text: str, option: str) -> None:
    """A connection URL in one of the accepted forms, before any link opens (exit 2)."""
    from sim.wire.urls import UrlError, parse

    try:
        parse(text, option, tcp_listen=option == "--listen")
    except UrlError as exc:
        raise UsageError(str(exc)) from None


def _cmd_bridge(args) -> int:
    from bridge.daemon.loop import run_bridge

    _check_url(args.connect, "--connect")
    cfg = load_config(args.config, args.set, args.controller)
    settings = settings_from_args(cfg, args)
    key = _signing_key(args)
    stop = _stop_on_signals()
    try:
        return run_bridge(config=cfg, connect=args.connect, settings=settings,
                          tlog_path=args.log, state_csv=args.state_csv, signing_key=key,
                          checkpoint_path=args.checkpoint,
                          checkpoint_period_s=args.checkpoint_period,
                          duration_s=args.duration, stop=stop)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _cmd_plant(args) -> int:
    from sim.plant_config import plant_settings
    from sim.vehicle.run import run_plant

    if args.ardupilot_json or not args.listen:
        return _cmd_plant_json(args)
    _check_speedup(args)
    _check_url(args.listen, "--listen")
    cfg = load_config(args.config, args.set)
    try:
        plant_settings(cfg)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None
    key = _signing_key(args)
    stop = _stop_on_signals()
    try:
        return run_plant(config=cfg, listen=args.listen, time_mode=args.time,
                         speedup=args.speedup, duration_s=args.duration,
                         truth_csv=args.truth, stop=stop, signing_key=key,
                         ready=lambda line: print(line, flush=True))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _cmd_plant_json(args) -> int:
    """`plant --ardupilot-json`: sim/ardupilot_json.py (issue 12)."""
    from sim.ardupilot_json import parse_address, run_json_plant
    from sim.thrusters import from_config

    if bool(args.listen) == bool(args.ardupilot_json):
        raise UsageError("give one of --listen URL or --ardupilot-json [HOST:]PORT")
    if args.time != "lockstep" or args.speedup is not None or args.signing_key:
        raise UsageError("--ardupilot-json is lockstep with the firmware: --time, --speedup "
                         "and --signing-key do not apply (give --speedup to the firmware)")
    if not (args.release_at >= 0.0 and math.isfinite(args.release_at)):
        raise UsageError(f"--release-at {args.release_at:g}: must be a time >= 0 s")
    cfg = load_config(args.config, args.set)
    try:
        parse_address(args.ardupilot_json)
        from_config(cfg)
    except (ValueError, config_mod.ConfigError) as exc:
        raise UsageError(str(exc)) from None
    stop = _stop_on_signals()
    try:
        return run_json_plant(config=cfg, address=args.ardupilot_json,
                              duration_s=args.duration, truth_csv=args.truth, stop=stop,
                              release_s=args.release_at,
                              keep_on_restart=args.keep_on_restart,
                              ready=lambda line: print(line, flush=True))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _cmd_sitl(args) -> int:
    from bridge.sitl.bundled import SitlError, id_mismatch, run_sitl
    from sim.metrics import summarize

    _check_speedup(args)
    if args.controller == "autopilot":
        return _stock_sitl(args)
    cfg = load_config(args.config, args.set, args.controller)
    settings = settings_from_args(cfg, args)  # the encoder and sources actually used
    if not args.autopilot:
        try:
            why = id_mismatch(cfg)
        except config_mod.ConfigError as exc:
            raise UsageError(str(exc)) from None
        if why:
            raise UsageError(f"{args.config}: {why}")
    _signing_key(args)  # fail early, with exit status 2, on a bad key file
    stop = _stop_on_signals()
    try:
        res = _firmware_sitl(cfg, args, stop) if args.autopilot else run_sitl(
                       config=cfg, config_path=args.config, duration_s=args.duration,
                       encoder=args.encoder, velocity_source=args.velocity_source,
                       position_source=args.position_source,
                       time_mode=args.time, speedup=args.speedup, tlog_path=args.log,
                       signing_key=args.signing_key, overrides=tuple(args.set),
                       work_dir=args.work_dir, sample_period_s=args.sample_period, stop=stop)
    except SitlError as exc:
        print(f"vesselguide sitl: {exc}", file=sys.stderr)
        return _interrupt_status(stop) if stop.is_set() else 1
    sc = cfg.scenario
    if args.autopilot:
        args.time = f"{args.autopilot}-{args.physics}"
        extra = {"vehicle_t0_ms": res.t0_ms, "speedup": args.speedup}
    else:
        extra = {}
    interrupted = res.interrupted
    if not res.rows:
        print("vesselguide sitl: " + ("interrupted before the first sample: nothing written"
                                      if interrupted else "the run produced no rows"),
              file=sys.stderr)
        return _interrupt_status(stop) if interrupted else 1
    summary = summarize(res.rows, sc.model.unknown_names, current_ned=sc.current_ned,
                        phi_u_true=sc.phi_u_true)
    summary.update(mode=f"sitl-{args.time}", wall_s=res.wall_s, steps=res.steps,
                   encoder=settings.encoder, velocity_source=settings.velocity_source,
                   position_source=settings.position_source,
                   control_rate_hz=sc.control_rate_hz, config=args.config,
                   overrides=list(args.set), tlog=args.log, interrupted=interrupted,
                   controller=sc.controller_type, **extra)
    write_csv(args.out, res.columns, res.rows)
    write_json(args.summary, summary)
    print(human_summary(summary))
    print(f"wrote {args.out} ({len(res.rows)} rows), {args.summary} and {args.log}")
    maybe_report(args.report, res.rows, res.columns, summary, cfg, "vesselguide sitl")
    return _said_interrupted(stop, summary, sc.duration_s if args.duration is None
                             else args.duration) if interrupted else 0


def _said_interrupted(stop, summary: dict, duration_s: float) -> int:
    """Say that the outputs hold a partial run; the exit status of the signal."""
    import signal

    name = signal.Signals(getattr(stop, "signum", signal.SIGINT)).name
    print(f"vesselguide sitl: interrupted by {name} at t = {summary['duration_s']:.0f} of "
          f"{duration_s:g} s: the outputs hold the partial run (\"interrupted\": true)",
          file=sys.stderr)
    return _interrupt_status(stop)


def _stock_sitl(args) -> int:
    """`sitl --autopilot ardurover --controller autopilot`: bridge/sitl/stock.py's run."""
    from bridge.sitl.firmware import FirmwareError, default_dir
    from bridge.sitl.stock import run_stock_sitl
    from sim.metrics import summarize

    if not args.autopilot:
        raise UsageError("--controller autopilot is the firmware's own navigation: it needs "
                         "--autopilot ardurover")
    cfg = load_config(args.config, args.set)
    if getattr(args, "path_from", None) == "mission":
        raise UsageError("--controller autopilot uploads the path as the vehicle's mission: "
                         "give --path-from FILE, not mission")
    stop = _stop_on_signals()
    try:
        res = run_stock_sitl(config=cfg, autopilot=args.autopilot,
                             ardupilot_dir=args.ardupilot_dir or default_dir(),
                             physics=args.physics, config_path=args.config,
                             overrides=tuple(args.set),
                             duration_s=args.duration, speedup=args.speedup,
                             tlog_path=args.log, work_dir=args.work_dir,
                             sample_period_s=args.sample_period, stop=stop)
    except (FirmwareError, config_mod.ConfigError) as exc:
        raise UsageError(str(exc)) from None
    except RuntimeError as exc:
        print(f"vesselguide sitl: {exc}", file=sys.stderr)
        return _interrupt_status(stop) if stop.is_set() else 1
    if not res.rows:
        print("vesselguide sitl: " + ("interrupted before the first sample: nothing written"
                                      if res.interrupted else "the run produced no rows"),
              file=sys.stderr)
        return _interrupt_status(stop) if res.interrupted else 1
    sc = cfg.scenario
    summary = summarize(res.rows, sc.model.unknown_names, current_ned=sc.current_ned,
                        phi_u_true=sc.phi_u_true)
    summary.update(mode=f"sitl-{args.autopilot}-{args.physics}", wall_s=res.wall_s,
                   steps=res.steps,
                   control_rate_hz=sc.control_rate_hz, config=args.config,
                   overrides=list(args.set), tlog=args.log, interrupted=res.interrupted,
                   controller="autopilot", vehicle_t0_ms=res.t0_ms, speedup=args.speedup,
                   completed=res.completed, t_complete_s=res.t_complete_s,
                   mission_items_reached=res.reached, autopilot_parameters=res.parameters)
    write_csv(args.out, res.columns, res.rows)
    write_json(args.summary, summary)
    print(human_summary(summary))
    done = (f"completed at t = {res.t_complete_s:.0f} s" if res.completed
            else "interrupted before completing the mission" if res.interrupted
            else "did NOT complete the mission")
    print(f"autopilot: {done} (within WP_RADIUS of the path's end)")
    print(f"wrote {args.out} ({len(res.rows)} rows), {args.summary} and {args.log}")
    maybe_report(args.report, res.rows, res.columns, summary, cfg, "vesselguide sitl")
    return _said_interrupted(stop, summary, sc.duration_s if args.duration is None
                             else args.duration) if res.interrupted else 0


def _firmware_sitl(cfg, args, stop=None):
    """`sitl --autopilot`: the run of bridge/sitl/firmware.py, or a UsageError."""
    from bridge.sitl.bundled import SitlError
    from bridge.sitl.firmware import FirmwareError, default_dir, run_firmware_sitl

    try:
        return run_firmware_sitl(
            config=cfg, config_path=args.config, autopilot=args.autopilot,
            ardupilot_dir=args.ardupilot_dir or default_dir(), physics=args.physics,
            duration_s=args.duration,
            speedup=args.speedup, tlog_path=args.log,
            overrides=tuple(args.set), work_dir=args.work_dir,
            sample_period_s=args.sample_period, stop=stop,
            extra_bridge_args=(*(["--encoder", args.encoder] if args.encoder else []),
                               *(["--velocity-source", args.velocity_source]
                                 if args.velocity_source else []),
                               *(["--position-source", args.position_source]
                                 if args.position_source else [])))
    except (FirmwareError, config_mod.ConfigError) as exc:
        raise UsageError(str(exc)) from None
    except RuntimeError as exc:
        raise SitlError(str(exc)) from None


def _interrupt_status(stop) -> int:
    """128 + the signal's number: 130 for SIGINT, 143 for SIGTERM (the shell's convention)."""
    import signal

    return 128 + int(getattr(stop, "signum", signal.SIGINT))


def _check_speedup(args) -> None:
    """--speedup paces a realtime run; without --time realtime it would be ignored."""
    if args.speedup is not None and args.time != "realtime" and not getattr(
            args, "autopilot", None):  # the firmware's own --speedup
        raise UsageError(f"--speedup {args.speedup:g} needs --time realtime (lockstep runs "
                         "as fast as the machine allows)")
    if args.speedup is None:
        args.speedup = 1.0
