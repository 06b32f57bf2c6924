"""The ``vesselguide`` command line: thin parsing over keyword-only ``run_*`` functions.

Exit status: 0 success, 1 a run that failed, 2 bad usage or bad configuration (one
line on stderr, never a traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import config as config_mod
from .output import human_summary, write_csv, write_json

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad arguments or inputs, reported as one line with exit status 2."""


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
                    "adaptive controller (15, 21, 24). Prints a summary; writes run.csv "
                    "(one row per --sample-period) and summary.json.",
    )
    s.add_argument("config", help="scenario file (TOML), e.g. configs/paper.toml")
    s.add_argument("--duration", type=_positive_float, metavar="S",
                   help="simulated seconds (default: simulation.duration_s of the config)")
    s.add_argument("--mode", choices=("continuous", "sampled"), default="sampled",
                   help="continuous: plant+controller by solve_ivp (reference); sampled: "
                        "plant RK4 at plant_rate_hz, controller at rate_hz with zero-order "
                        "hold (default)")
    s.add_argument("--sample-period", type=_positive_float, metavar="S",
                   help="output row period (default: simulation.sample_period_s, 1 s)")
    s.add_argument("--out", default="run.csv", metavar="CSV", help="default: run.csv")
    s.add_argument("--summary", default="summary.json", metavar="JSON",
                   help="default: summary.json")
    s.set_defaults(func=_cmd_sim)

    b = sub.add_parser(
        "bridge", help="run the bridge daemon against a vehicle's MAVLink endpoint",
        description="Read telemetry from the vehicle, run the adaptive controller on each fresh "
                    "state, send force/torque setpoints. Stops on SIGINT/SIGTERM (zero thrust "
                    "sent, logs closed, exit 0).",
    )
    b.add_argument("config", help="scenario file (TOML): vessel, path, gains, [bridge] settings")
    b.add_argument("--connect", required=True, metavar="URL",
                   help="pymavlink connection string, e.g. udpout:127.0.0.1:14550, "
                        "udpin:0.0.0.0:14551, tcp:host:5760, /dev/ttyUSB0")
    _bridge_options(b)
    b.add_argument("--log", metavar="TLOG", help="append every packet in and out to this tlog")
    b.add_argument("--state-csv", metavar="CSV",
                   help="write the controller state of every step (full precision)")
    b.add_argument("--duration", type=_positive_float, metavar="S",
                   help="stop after S seconds of wall time (default: run until signalled)")
    b.set_defaults(func=_cmd_bridge)

    pl = sub.add_parser(
        "plant", help="run the bundled software vessel as a MAVLink vehicle",
        description="Integrate the vessel of a scenario (dynamics (8), current) and speak "
                    "MAVLink like a vehicle: telemetry out, force/torque setpoints in.",
    )
    pl.add_argument("config", help="scenario file (TOML)")
    pl.add_argument("--listen", required=True, metavar="URL",
                    help="pymavlink connection string, e.g. udpin:127.0.0.1:0 (port 0: any "
                         "free port; the bound address is printed as READY host:port)")
    pl.add_argument("--time", choices=("lockstep", "realtime"), default="lockstep",
                    help="lockstep: wait for each setpoint (deterministic, fast); realtime: "
                         "paced by the wall clock")
    pl.add_argument("--speedup", type=_positive_float, default=1.0,
                    help="realtime mode: simulated seconds per wall second (default 1)")
    pl.add_argument("--duration", type=_positive_float, metavar="S",
                    help="simulated seconds (default: simulation.duration_s)")
    pl.add_argument("--truth", metavar="CSV", help="write the true state every control step")
    pl.set_defaults(func=_cmd_plant)

    st = sub.add_parser(
        "sitl", help="plant and bridge as separate processes over loopback UDP",
        description="Start the bundled plant and the bridge on loopback (free ports), run for "
                    "the simulated duration, stop both, and write the same CSV and summary as "
                    "`sim` (from the plant's truth), plus the tlog.",
    )
    st.add_argument("config", help="scenario file (TOML)")
    st.add_argument("--duration", type=_positive_float, metavar="S",
                    help="simulated seconds (default: simulation.duration_s)")
    st.add_argument("--encoder", choices=ENCODERS,
                    help="setpoint message (default: [bridge] encoder or manual_control)")
    st.add_argument("--velocity-source", choices=("water", "ground"),
                    help="water: VEL_WATER (default); ground: LOCAL_POSITION_NED velocity "
                         "minus the current estimate")
    st.add_argument("--time", choices=("lockstep", "realtime"), default="lockstep")
    st.add_argument("--speedup", type=_positive_float, default=1.0,
                    help="realtime mode: simulated seconds per wall second")
    st.add_argument("--log", metavar="TLOG", default="run.tlog", help="default: run.tlog")
    st.add_argument("--out", default="run.csv", metavar="CSV", help="default: run.csv")
    st.add_argument("--summary", default="summary.json", metavar="JSON",
                    help="default: summary.json")
    st.add_argument("--sample-period", type=_positive_float, metavar="S",
                    help="output row period (default: simulation.sample_period_s)")
    st.add_argument("--work-dir", metavar="DIR",
                    help="keep the processes' logs and CSVs here (default: a temporary dir)")
    st.set_defaults(func=_cmd_sitl)
    return p


ENCODERS = ("manual_control", "rc_override", "actuator_control_target")


def _bridge_options(b) -> None:
    b.add_argument("--encoder", choices=ENCODERS,
                   help="setpoint message (default: [bridge] encoder or manual_control)")
    b.add_argument("--velocity-source", choices=("water", "ground"),
                   help="default: [bridge] velocity_source or water")
    b.add_argument("--position-source", choices=("local", "global"),
                   help="LOCAL_POSITION_NED or GLOBAL_POSITION_INT (default: local)")


def _stop_on_signals():
    """A threading.Event set by SIGINT/SIGTERM (the loops check it and stop cleanly)."""
    import signal
    import threading

    stop = threading.Event()

    def handler(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def _cmd_bridge(args) -> int:
    from .codecs import Encoder
    from .core import PositionSource, VelocitySource
    from .daemon import bridge_settings, run_bridge

    cfg = _load(args.config)
    try:
        settings = bridge_settings(
            cfg,
            encoder=Encoder(args.encoder) if args.encoder else None,
            velocity_source=VelocitySource(args.velocity_source) if args.velocity_source
            else None,
            position_source=PositionSource(args.position_source) if args.position_source
            else None)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None
    stop = _stop_on_signals()
    try:
        return run_bridge(config=cfg, connect=args.connect, settings=settings,
                          tlog_path=args.log, state_csv=args.state_csv,
                          duration_s=args.duration, stop=stop)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _cmd_plant(args) -> int:
    from sim.mavlink_plant import plant_settings, run_plant

    cfg = _load(args.config)
    try:
        plant_settings(cfg)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None
    stop = _stop_on_signals()
    try:
        return run_plant(config=cfg, listen=args.listen, time_mode=args.time,
                         speedup=args.speedup, duration_s=args.duration,
                         truth_csv=args.truth, stop=stop,
                         ready=lambda line: print(line, flush=True))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _cmd_sitl(args) -> int:
    from sim.metrics import summarize

    from .sitl import SitlError, run_sitl

    cfg = _load(args.config)
    try:
        res = run_sitl(config=cfg, config_path=args.config, duration_s=args.duration,
                       encoder=args.encoder, velocity_source=args.velocity_source,
                       time_mode=args.time, speedup=args.speedup, tlog_path=args.log,
                       work_dir=args.work_dir, sample_period_s=args.sample_period)
    except SitlError as exc:
        print(f"vesselguide sitl: {exc}", file=sys.stderr)
        return 1
    sc = cfg.scenario
    if not res.rows:
        print("vesselguide sitl: the run produced no rows", file=sys.stderr)
        return 1
    summary = summarize(res.rows, sc.model.unknown_names, current_ned=sc.current_ned,
                        phi_u_true=sc.phi_u_true)
    summary.update(mode=f"sitl-{args.time}", wall_s=res.wall_s, steps=res.steps,
                   encoder=args.encoder or "config", velocity_source=args.velocity_source
                   or "config", control_rate_hz=sc.control_rate_hz, config=args.config,
                   tlog=args.log)
    write_csv(args.out, res.columns, res.rows)
    write_json(args.summary, summary)
    print(human_summary(summary))
    print(f"wrote {args.out} ({len(res.rows)} rows), {args.summary} and {args.log}")
    return 0


def _load(path: str):
    try:
        return config_mod.load(path)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None


def run_sim(*, config_path: str, mode: str = "sampled", duration_s: float | None = None,
            sample_period_s: float | None = None) -> tuple[list[str], list[dict], dict]:
    """Run a scenario in process; return (columns, rows, summary)."""
    from sim.metrics import summarize
    from sim.runner import Mode, run

    cfg = _load(config_path)
    sc = cfg.scenario
    try:
        res = run(sc, mode=Mode(mode), duration_s=duration_s, sample_period_s=sample_period_s)
    except ValueError as exc:
        raise UsageError(f"{config_path}: {exc}") from None
    summary = summarize(res.rows, sc.model.unknown_names, current_ned=sc.current_ned,
                        phi_u_true=sc.phi_u_true)
    summary.update(mode=mode, wall_s=res.wall_s, control_rate_hz=sc.control_rate_hz,
                   plant_rate_hz=sc.plant_rate_hz, config=config_path)
    return list(res.columns), res.rows, summary


def _cmd_sim(args) -> int:
    cols, rows, summary = run_sim(config_path=args.config, mode=args.mode,
                                  duration_s=args.duration, sample_period_s=args.sample_period)
    write_csv(args.out, cols, rows)
    write_json(args.summary, summary)
    print(human_summary(summary))
    print(f"wrote {args.out} ({len(rows)} rows) and {args.summary}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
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
