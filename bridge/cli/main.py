"""The ``vesselguide`` command line: thin parsing over keyword-only ``run_*`` functions.

Exit status: 0 success, 1 a run that failed, 2 bad usage or bad configuration (one
line on stderr, never a traceback).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from bridge.cli.runs import UsageError, load_config, run_sim  # noqa: F401  (run_sim: the API)
from bridge.replay.verdict import check_verdict
from sim import config as config_mod
from sim.output import human_summary, write_csv, write_json
from sim.wire import codecs as codecs_mod

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not usage + message
        raise UsageError(f"{self.prog}: {message} (see --help)")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number: {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="vesselguide",
        description="Adaptive path-following for fully-actuated surface vessels "
                    "(Almeida, Silvestre & Pascoal 2007), in process or over MAVLink.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    s = sub.add_parser(
        "sim", help="run a scenario in process (no MAVLink) and write its CSV and summary",
        description="Run the closed loop of a scenario file in process: plant (8) and the "
                    "adaptive controller (15, 21, 24), or another of --controller. Prints a "
                    "summary; writes run.csv (one row per --sample-period) and summary.json "
                    "(the same columns and keys for every controller).",
    )
    s.add_argument("config", help="scenario file (TOML), e.g. configs/paper.toml")
    _sim_duration_option(s)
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
    _controller_option(s)
    _run_output_options(s, "run.csv", "summary.json")
    _set_option(s)
    _path_from_option(s, mission=False)
    s.set_defaults(func=_cmd_sim)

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
    _bridge_options(b)
    _vehicle_options(b)
    b.add_argument("--log", metavar="TLOG",
                   help="append to this tlog every packet sent and every received packet "
                        "that passed the id, CRC and signature checks (the rest is counted)")
    b.add_argument("--state-csv", metavar="CSV",
                   help="write the controller state of every step (full precision)")
    b.add_argument("--duration", type=_positive_float, metavar="S",
                   help="stop after S seconds of WALL-CLOCK time (unlike sim, sitl and plant, "
                        "whose --duration is simulated time; default: run until signalled)")
    b.add_argument("--checkpoint", metavar="JSON",
                   help="save the controller state (gamma, current and damping estimates) "
                        "here every --checkpoint-period s, atomically, and resume from it "
                        "on start")
    b.add_argument("--checkpoint-period", type=_positive_float, default=1.0, metavar="S",
                   help="default: 1 s")
    _signing_option(b)
    _set_option(b)
    _path_from_option(b)
    _params_file_option(b)
    _controller_option(b)
    b.set_defaults(func=_cmd_bridge)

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
    _time_options(pl)
    _sim_duration_option(pl)
    pl.add_argument("--truth", metavar="CSV", help="write the true state every control step")
    _signing_option(pl)
    _set_option(pl)
    pl.set_defaults(func=_cmd_plant)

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
    _sim_duration_option(st)
    _bridge_options(st)
    _time_options(st)
    st.add_argument("--log", metavar="TLOG", default="run.tlog", help="default: run.tlog")
    _run_output_options(st, "run.csv", "summary.json")
    _signing_option(st)
    st.add_argument("--work-dir", metavar="DIR",
                    help="keep the processes' logs and CSVs here (default: a temporary dir)")
    st.add_argument("--autopilot", choices=("ardusub", "ardurover"),
                    help="fly real ArduPilot SITL firmware instead of the bundled plant "
                         "(--speedup is then the firmware's: simulated seconds per wall "
                         "second, default 1; 5 keeps the bridge's latency small)")
    st.add_argument("--ardupilot-dir", metavar="DIR",
                    help="folder with bin/ardusub, bin/ardurover and params/ (default: "
                         "$VESSELGUIDE_ARDUPILOT_DIR or ../shared/ardupilot-sitl)")
    st.add_argument("--physics", choices=("builtin", "bundled"), default="builtin",
                    help="with --autopilot: the firmware's own vehicle model (builtin; truth "
                         "from its SIM_STATE) or the bundled plant as its JSON physics "
                         "(bundled: --model JSON, `plant --ardupilot-json`, [thrusters])")
    _set_option(st)
    _path_from_option(st)
    _params_file_option(st)
    _controller_option(st)
    st.set_defaults(func=_cmd_sitl)

    r = sub.add_parser(
        "replay", help="re-run the controller over a recorded tlog",
        description="Feed a tlog's vehicle telemetry, in recorded order, through the bridge's "
                    "own decoding and control path to a fresh controller built from CONFIG. "
                    "--check compares with the setpoints the bridge recorded; --set re-runs "
                    "with other settings (open loop) and says how the setpoints differ. "
                    "A ground station's parameter changes and commands, and with --path-from "
                    "mission the mission the bridge downloaded, are applied at the step the "
                    "live bridge applied them. "
                    "The log is streamed (memory does not grow with its length); an empty "
                    "file, a file that is not a tlog, or a log with no telemetry or no "
                    "position to control from exits 2 saying which.",
    )
    r.add_argument("log", metavar="LOG.tlog")
    r.add_argument("--config", required=True, help="scenario file (TOML)")
    _run_output_options(r, "replay.csv", "replay_summary.json")
    r.add_argument("--check", action="store_true",
                   help="exit 1 unless every recorded setpoint is reproduced exactly (with "
                        "the controller that recorded them: another controller's setpoints "
                        "differ, and the verdict says so)")
    _controller_option(r)
    _set_option(r)
    _bridge_options(r)
    _path_from_option(r, replay=True)
    r.set_defaults(func=_cmd_replay)

    rp = sub.add_parser(
        "report", help="figures (the paper's Fig. 2-5 and more) and report.md from a run",
        description="INPUT is a run CSV (from sim, sitl or replay) or a tlog (replayed first, "
                    "which needs --config). Needs the plot extra (matplotlib).",
    )
    rp.add_argument("input", metavar="INPUT", help="run.csv or LOG.tlog")
    rp.add_argument("--out", required=True, metavar="DIR")
    rp.add_argument("--config", help="scenario file: draws the whole path, the true current "
                                     "and parameters, the actuator limits (default: the "
                                     "config the summary records, with its --set overrides)")
    rp.add_argument("--summary", metavar="JSON",
                    help="summary.json to tabulate (default: summary.json beside a run CSV, "
                         "if there is one)")
    rp.set_defaults(func=_cmd_report)

    be = sub.add_parser(
        "bench", help="speed and control-quality benchmarks (python -m benchmarks)",
        description="Speed of the controller, the simulation, SITL, the bridge and replay, and "
                    "control quality against baselines; prints tables and writes a JSON file.",
    )
    be.add_argument("--quick", action="store_true", help="small sizes, well under a minute")
    be.add_argument("--out", metavar="JSON",
                    help="default: benchmarks/results.json (the README's figures) for a full "
                         "run, out/bench-quick.json with --quick")
    be.set_defaults(func=_cmd_bench)

    from bridge.analysis.campaign import add_parser as add_campaign_parser
    add_campaign_parser(sub, _positive_int).set_defaults(func=_cmd_campaign)
    from bridge.sitl.calibrate import add_parser as add_calibrate_parser
    add_calibrate_parser(sub).set_defaults(func=_cmd_calibrate)
    return p


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1: {text!r}")
    return v


def _cmd_campaign(args) -> int:
    from bridge.analysis.campaign import SpecError, command

    try:
        return command(args)
    except SpecError as exc:
        raise UsageError(str(exc)) from None


def _cmd_calibrate(args) -> int:
    from bridge.sitl.calibrate import CalibrationError, command

    try:
        return command(args)
    except (CalibrationError, config_mod.ConfigError) as exc:
        raise UsageError(str(exc)) from None


def _cmd_bench(args) -> int:
    # A child process, not an import: benchmarks sit on top of bridge and sim and import
    # them, so nothing in the package imports benchmarks (tests/test_layers.py).
    import subprocess

    argv = (["--quick"] if args.quick else []) + (["--out", args.out] if args.out else [])
    return subprocess.call([sys.executable, "-m", "benchmarks", *argv])


#: the --encoder choices: the names of sim.wire.codecs.SETPOINT_CODECS
ENCODERS = codecs_mod.ENCODER_NAMES


def _bridge_settings(cfg, args):
    """[bridge] of the config with the command line's --encoder/--*-source on top."""
    from bridge.core.autopilot import SupervisorSettings
    from bridge.core.settings import bridge_settings
    vehicle = (SupervisorSettings(arm=args.arm, mode=args.mode)
               if getattr(args, "arm", False) or getattr(args, "mode", None) else None)
    try:
        return bridge_settings(cfg, encoder=args.encoder, velocity_source=args.velocity_source,
                               position_source=args.position_source, vehicle=vehicle)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None


def _controller_option(p) -> None:
    from controller.registry import DEFAULT, names
    p.add_argument("--controller", choices=names(), metavar="NAME",
                   help=f"the controller ({', '.join(names())}; controller/registry.py): "
                        "adaptive is the paper's law, oracle the same backstepping given the "
                        "true current and damping, pid the tuned baseline of "
                        "controller/baselines.py; overrides [controller] type (default "
                        f"{DEFAULT})")


def _sim_duration_option(p) -> None:
    p.add_argument("--duration", type=_positive_float, metavar="S",
                   help="SIMULATED seconds (vehicle time, not wall-clock time; default: "
                        "simulation.duration_s of the config)")


def _time_options(p) -> None:
    p.add_argument("--time", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (default): the plant waits for each setpoint (deterministic, "
                        "as fast as the machine allows); realtime: paced by the wall clock")
    p.add_argument("--speedup", type=_positive_float, default=None, metavar="F",
                   help="with --time realtime only: simulated seconds per wall second "
                        "(default 1)")


def _run_output_options(p, csv_default: str, json_default: str) -> None:
    p.add_argument("--out", default=csv_default, metavar="CSV", help=f"default: {csv_default}")
    p.add_argument("--summary", default=json_default, metavar="JSON",
                   help=f"default: {json_default}")
    p.add_argument("--sample-period", type=_positive_float, metavar="S",
                   help="output row period (default: simulation.sample_period_s, 1 s)")
    p.add_argument("--report", metavar="DIR", help="also write figures and report.md to DIR")


def _bridge_options(b) -> None:
    b.add_argument("--encoder", choices=ENCODERS,
                   help="setpoint message (default: [bridge] encoder or manual_control)")
    b.add_argument("--velocity-source", choices=("water", "ground", "observer"),
                   help="water: DEBUG_VECT VEL_WATER; ground: J^T(v_ground - vc_hat) (for "
                        "comparison); observer: an EKF on GNSS, heading and the applied "
                        "wrench ([observer]); default: [bridge] velocity_source or water, "
                        "switching to observer when no VEL_WATER arrives")
    b.add_argument("--position-source", choices=("local", "global"),
                   help="LOCAL_POSITION_NED or GLOBAL_POSITION_INT (default: local)")


def _vehicle_options(b) -> None:
    from bridge.core.autopilot import MODE_NAMES
    b.add_argument("--arm", action="store_true",
                   help="ArduPilot: arm the vehicle once at the start (for SITL and tests; by "
                        "default the bridge never arms and waits for the operator)")
    b.add_argument("--mode", choices=sorted(MODE_NAMES), metavar="NAME",
                   help="ArduPilot: select this mode once at the start, and command only while "
                        "in it (default: wait for the operator to select MANUAL)")


def _set_option(p) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (TOML syntax), e.g. "
                        "--set controller.K2=[150,150,150]; repeatable")


def _path_from_option(p, mission: bool = True, replay: bool = False) -> None:
    what = ("; 'mission': the mission as the recorded bridge downloaded it (read from the "
            "log, applied at the step it was)" if replay else
            "; 'mission': download the vehicle's mission" if mission else "")
    p.add_argument("--path-from", metavar="mission|FILE" if mission or replay else "FILE",
                   help="follow a mission instead of [path]: a QGroundControl .plan, a QGC WPL "
                        "110 .waypoints file or a lat,lon[,speed] .csv, converted about "
                        "[origin]" + what)


def _params_file_option(p) -> None:
    p.add_argument("--params-file", metavar="FILE",
                   help="the bridge's parameters (VG_*): read on start if present, written "
                        "on every change accepted from the ground station")


def _apply_path_from(args) -> None:
    """--path-from FILE is the override path = {type = "waypoints", file = FILE};
    --path-from mission is gcs.path_from = "mission"; --params-file F gcs.params_file."""
    import json
    import os

    if getattr(args, "params_file", None):
        pf = json.dumps(os.path.abspath(args.params_file))
        args.set = [*args.set, f"gcs.params_file={pf}"]
    src = getattr(args, "path_from", None)
    if not src:
        return
    if src == "mission":
        if args.command == "sim":
            raise UsageError(f"{args.command}: --path-from mission needs a vehicle to download "
                             "the mission from (give a mission FILE)")
        args.set = [*args.set, 'gcs.path_from="mission"']
        return
    if not os.path.isfile(src):
        raise UsageError(f"--path-from {src}: no such mission file")
    file = json.dumps(os.path.abspath(src))
    args.set = [*args.set, f"path={{type = \"waypoints\", file = {file}}}"]


def _signing_option(p) -> None:
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: a 32-byte key, or a passphrase (SHA-256 as MAVProxy "
                        "does); the file must not be readable by others. With a key only "
                        "signed packets are accepted.")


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
        parse(text, option)
    except UrlError as exc:
        raise UsageError(str(exc)) from None


def _cmd_bridge(args) -> int:
    from bridge.daemon.loop import run_bridge

    _check_url(args.connect, "--connect")
    cfg = load_config(args.config, args.set, args.controller)
    settings = _bridge_settings(cfg, args)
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
                              ready=lambda line: print(line, flush=True))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _cmd_sitl(args) -> int:
    from bridge.sitl.bundled import SitlError, run_sitl
    from sim.metrics import summarize

    _check_speedup(args)
    cfg = load_config(args.config, args.set, args.controller)
    settings = _bridge_settings(cfg, args)  # the encoder and sources actually used
    _signing_key(args)  # fail early, with exit status 2, on a bad key file
    stop = _stop_on_signals()
    try:
        res = _firmware_sitl(cfg, args) if args.autopilot else run_sitl(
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
    # a firmware run (bridge/sitl/firmware.py) is not interruptible this way yet
    interrupted = getattr(res, "interrupted", False)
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
    _maybe_report(args.report, res.rows, res.columns, summary, cfg, "vesselguide sitl")
    if interrupted:
        import signal

        name = signal.Signals(getattr(stop, "signum", signal.SIGINT)).name
        T = sc.duration_s if args.duration is None else args.duration
        print(f"vesselguide sitl: interrupted by {name} at t = {summary['duration_s']:.0f} of "
              f"{T:g} s: the outputs hold the partial run (\"interrupted\": true)",
              file=sys.stderr)
        return _interrupt_status(stop)
    return 0


def _firmware_sitl(cfg, args):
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
            sample_period_s=args.sample_period,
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


def _cmd_sim(args) -> int:
    cols, rows, summary = run_sim(config_path=args.config, mode=args.mode,
                                  duration_s=args.duration, sample_period_s=args.sample_period,
                                  velocity_source=args.velocity_source, overrides=args.set,
                                  controller=args.controller)
    write_csv(args.out, cols, rows)
    write_json(args.summary, summary)
    print(human_summary(summary))
    print(f"wrote {args.out} ({len(rows)} rows) and {args.summary}")
    _maybe_report(args.report, rows, cols, summary,
                  load_config(args.config, args.set, args.controller),
                  "vesselguide sim")
    return 0


def _maybe_report(out_dir, rows, cols, summary, cfg, title) -> None:
    if not out_dir:
        return
    from bridge.analysis.report import PlotExtraMissing, write_report

    skipped: dict[str, str] = {}
    try:
        paths = write_report(rows=rows, columns=list(cols), out_dir=out_dir, summary=summary,
                             config=cfg, title=title, skipped=skipped)
    except PlotExtraMissing as exc:
        raise UsageError(str(exc)) from None
    _say_report(paths, skipped, "vesselguide")


def _cmd_replay(args) -> int:
    import time

    from bridge.replay.player import ReplayInputError, replay, tty_progress
    from sim.output import CsvRowStream
    from sim.runner import columns

    cfg = load_config(args.config, args.set, args.controller)
    settings = _bridge_settings(cfg, args)
    t0 = time.perf_counter()
    # streamed: rows go to the CSV as they are made (written atomically at the end)
    csv_out = CsvRowStream(args.out, columns(cfg.scenario.model.unknown_names))
    try:
        res = replay(config=cfg, path=args.log, settings=settings,
                     encoder_given=args.encoder is not None,
                     sample_period_s=args.sample_period, progress=tty_progress(),
                     on_row=csv_out.write, keep_rows=bool(args.report))
    except FileNotFoundError:
        csv_out.abort()
        raise UsageError(f"{args.log}: no such log file") from None
    except ReplayInputError as exc:
        csv_out.abort()
        raise UsageError(f"{args.log}: {exc}") from None
    except BaseException:
        csv_out.abort()
        raise
    wall = time.perf_counter() - t0
    for note in res.notes:
        print(f"vesselguide replay: {note}", file=sys.stderr)
    summary = res.summary()
    cmp = res.comparison()
    summary.update(
        log=args.log, messages=res.messages, log_span_s=res.log_span_s, wall_s=wall,
        messages_per_s=res.messages / wall if wall > 0 else None,
        steps=res.counters.steps, skipped=dict(res.skipped), notes=res.notes,
        velocity_source=res.velocity_source, config=args.config, overrides=args.set,
        comparison=cmp, controller=cfg.scenario.controller_type, gcs_events=res.gcs_events)
    csv_out.close()
    write_json(args.summary, summary)
    skipped = ", ".join(f"{k} {v}" for k, v in sorted(res.skipped.items())) or "none"
    print(f"replayed {res.messages} messages ({res.log_span_s:.1f} s of log) in {wall:.2f} s: "
          f"{res.counters.steps} control steps; skipped: {skipped}")
    if cmp["steps_recorded"]:
        print(f"setpoints: {cmp['steps_compared']} compared with the recording, "
              f"{cmp['steps_differing']} differ; max |dtau| "
              + ", ".join(f"{v:.4g}" for v in cmp["max_abs_dtau"]) + " (N, N, N m)")
    else:
        print("setpoints: the log holds no recorded bridge setpoints to compare with")
    if res.n_rows:
        print(human_summary(summary))
    print(f"wrote {args.out} ({res.n_rows} rows) and {args.summary}")
    _maybe_report(args.report, res.rows, res.columns, summary, cfg, f"replay of {args.log}")
    if args.check:
        rc, out, err = check_verdict(cmp, cfg.scenario.controller_type,
                                     load_config(args.config, args.set).scenario.controller_type)
        for line in out:
            print(line)
        for line in err:
            print(line, file=sys.stderr)
        return rc
    return 0


RUN_COLUMNS = ("t", "x", "y", "pos_err")  # what every run CSV has and a report needs


def _read_summary(path: str) -> dict:
    import json

    try:
        with open(path, encoding="utf-8") as fh:
            summary = json.load(fh)
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: cannot read the summary: {exc}") from None
    if not isinstance(summary, dict):
        raise UsageError(f"{path}: not a summary (a JSON object of figures)")
    return summary


def _report_config(args, summary: dict | None, summary_path: str | None):
    """--config, else the config the summary records (said on stderr), else None (said)."""
    from pathlib import Path

    if args.config:
        return load_config(args.config)
    named = summary.get("config") if summary else None
    if isinstance(named, str) and named:
        sets = [x for x in summary.get("overrides") or [] if isinstance(x, str)]
        candidates = [Path(named)]
        if not Path(named).is_absolute() and summary_path:
            candidates.append(Path(summary_path).resolve().parent / named)
        for cand in candidates:
            if cand.is_file():
                print(f"vesselguide report: config {cand} (recorded in {summary_path})"
                      + (f" with --set {' '.join(sets)}" if sets else ""), file=sys.stderr)
                return load_config(str(cand), sets)
        print(f"vesselguide report: {summary_path} names the config {named}, which is not "
              "there: the figures lack the whole path, the true current and the relative "
              "parameter errors (give --config)", file=sys.stderr)
        return None
    print("vesselguide report: no --config (and no summary naming one): the figures lack the "
          "whole path, the true current and the relative parameter errors", file=sys.stderr)
    return None


def _cmd_report(args) -> int:
    from pathlib import Path

    from bridge.analysis.report import PlotExtraMissing, write_report
    from sim.output import read_csv

    summary_path = args.summary
    guessed = False
    if summary_path is None:  # sim and sitl write summary.json beside run.csv
        beside = Path(args.input).with_name("summary.json")
        if beside.is_file() and not args.input.endswith(".tlog"):
            summary_path, guessed = str(beside), True
    summary = _read_summary(summary_path) if summary_path else None
    if args.input.endswith(".tlog"):
        if args.config is None and not (summary and summary.get("config")):
            raise UsageError("a tlog input needs --config (or a --summary naming one) to be "
                             "replayed")
        if not Path(args.input).is_file():
            raise UsageError(f"{args.input}: no such log file")
        cfg = _report_config(args, summary, summary_path)
        if cfg is None:
            raise UsageError("a tlog input needs --config to be replayed")
        from bridge.core.settings import bridge_settings
        from bridge.replay.player import ReplayInputError, replay
        try:
            res = replay(config=cfg, path=args.input, settings=bridge_settings(cfg))
        except FileNotFoundError:
            raise UsageError(f"{args.input}: no such log file") from None
        except ReplayInputError as exc:
            raise UsageError(f"{args.input}: {exc}") from None
        rows, cols = res.rows, list(res.columns)
    else:
        try:
            cols, rows = read_csv(args.input)
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"{args.input}: cannot read a run CSV: "
                             f"{getattr(exc, 'strerror', None) or exc}") from None
        except (ValueError, StopIteration):
            raise UsageError(f"{args.input}: not a run CSV of sim, sitl or replay (rows that "
                             "do not match the header, or text that is not numbers)") from None
        missing = [c for c in RUN_COLUMNS if c not in cols]
        if missing:
            raise UsageError(f"{args.input}: not a run CSV of sim, sitl or replay (no "
                             f"{', '.join(missing)} column)")
        if guessed and rows and not _same_run(summary, rows):
            print(f"vesselguide report: {summary_path} is not this run's summary (another "
                  "duration): not used", file=sys.stderr)
            summary = summary_path = None
        cfg = _report_config(args, summary, summary_path)
    if not rows:
        raise UsageError(f"{args.input}: no rows to plot")
    skipped: dict[str, str] = {}
    try:
        paths = write_report(rows=rows, columns=cols, out_dir=args.out, summary=summary,
                             config=cfg, title=f"vesselguide report of {args.input}",
                             skipped=skipped)
    except PlotExtraMissing as exc:
        raise UsageError(str(exc)) from None
    _say_report(paths, skipped, "vesselguide report")
    return 0


def _same_run(summary: dict, rows: list[dict]) -> bool:
    """Whether a summary found beside a CSV describes it (same duration)."""
    d = summary.get("duration_s")
    t0, t1 = rows[0].get("t"), rows[-1].get("t")
    return (isinstance(d, (int, float)) and t0 is not None and t1 is not None
            and abs(d - (t1 - t0)) < 1e-6)


def _say_report(paths, skipped, who: str) -> None:
    for name, why in skipped.items():
        print(f"{who}: {name}.png not drawn: {why}", file=sys.stderr)
    print(f"wrote {len(paths) - 1} figures ({paths['report'].parent}/*.png) and "
          f"{paths['report']}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        _apply_path_from(args)
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"vesselguide: {exc}" if not str(exc).startswith("vesselguide") else str(exc),
              file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        name = f"{exc.filename}: " if exc.filename else ""
        print(f"vesselguide: {name}{exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def entry_point() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entry_point()
