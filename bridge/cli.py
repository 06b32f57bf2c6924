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
    _sim_duration_option(s)
    s.add_argument("--mode", choices=("continuous", "sampled"), default="sampled",
                   help="continuous: plant+controller by solve_ivp (reference); sampled: "
                        "plant RK4 at plant_rate_hz, controller at rate_hz with zero-order "
                        "hold (default)")
    _run_output_options(s, "run.csv", "summary.json")
    _set_option(s)
    _path_from_option(s, mission=False)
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
                    "`sim` (from the plant's truth), plus the tlog.",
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
    _set_option(st)
    _path_from_option(st)
    _params_file_option(st)
    st.set_defaults(func=_cmd_sitl)

    r = sub.add_parser(
        "replay", help="re-run the controller over a recorded tlog",
        description="Feed a tlog's vehicle telemetry, in recorded order, through the bridge's "
                    "own decoding and control path to a fresh controller built from CONFIG. "
                    "--check compares with the setpoints the bridge recorded; --set re-runs "
                    "with other settings (open loop) and says how the setpoints differ.",
    )
    r.add_argument("log", metavar="LOG.tlog")
    r.add_argument("--config", required=True, help="scenario file (TOML)")
    _run_output_options(r, "replay.csv", "replay_summary.json")
    r.add_argument("--check", action="store_true",
                   help="exit 1 unless every recorded setpoint is reproduced exactly")
    _set_option(r)
    _bridge_options(r)
    _path_from_option(r, mission=False)
    r.set_defaults(func=_cmd_replay)

    rp = sub.add_parser(
        "report", help="figures (the paper's Fig. 2-5 and more) and report.md from a run",
        description="INPUT is a run CSV (from sim, sitl or replay) or a tlog (replayed first, "
                    "which needs --config). Needs the plot extra (matplotlib).",
    )
    rp.add_argument("input", metavar="INPUT", help="run.csv or LOG.tlog")
    rp.add_argument("--out", required=True, metavar="DIR")
    rp.add_argument("--config", help="scenario file: draws the whole path, the true current "
                                     "and parameters, the actuator limits")
    rp.add_argument("--summary", metavar="JSON", help="summary.json to tabulate")
    rp.set_defaults(func=_cmd_report)

    be = sub.add_parser(
        "bench", help="speed and control-quality benchmarks (python -m benchmarks)",
        description="Speed of the controller, the simulation, SITL, the bridge and replay, and "
                    "control quality against baselines; prints tables and writes a JSON file.",
    )
    be.add_argument("--quick", action="store_true", help="small sizes, well under a minute")
    be.add_argument("--out", metavar="JSON", help="default: benchmarks/results.json")
    be.set_defaults(func=_cmd_bench)
    return p


def _cmd_bench(args) -> int:
    from benchmarks.suite import main as bench_main

    return bench_main((["--quick"] if args.quick else []) + (["--out", args.out] if args.out
                                                             else []))


ENCODERS = ("manual_control", "rc_override", "actuator_control_target")


def _bridge_settings(cfg, args):
    """[bridge] of the config with the command line's --encoder/--*-source on top."""
    from .daemon import bridge_settings

    try:
        return bridge_settings(cfg, encoder=args.encoder, velocity_source=args.velocity_source,
                               position_source=args.position_source)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None


def _sim_duration_option(p) -> None:
    p.add_argument("--duration", type=_positive_float, metavar="S",
                   help="simulated seconds (default: simulation.duration_s of the config)")


def _time_options(p) -> None:
    p.add_argument("--time", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: the plant waits for each setpoint (deterministic, as fast "
                        "as the machine allows); realtime: paced by the wall clock")
    p.add_argument("--speedup", type=_positive_float, default=1.0,
                   help="realtime mode: simulated seconds per wall second (default 1)")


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
    b.add_argument("--velocity-source", choices=("water", "ground"),
                   help="default: [bridge] velocity_source or water")
    b.add_argument("--position-source", choices=("local", "global"),
                   help="LOCAL_POSITION_NED or GLOBAL_POSITION_INT (default: local)")


def _set_option(p) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (TOML syntax), e.g. "
                        "--set controller.K2=[150,150,150]; repeatable")


def _path_from_option(p, mission: bool = True) -> None:
    p.add_argument("--path-from", metavar="mission|FILE" if mission else "FILE",
                   help="follow a mission instead of [path]: a QGroundControl .plan, a QGC WPL "
                        "110 .waypoints file or a lat,lon[,speed] .csv, converted about "
                        "[origin]" + ("; 'mission': download the vehicle's mission" if mission
                                      else ""))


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
        if args.command in ("sim", "replay"):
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
    from .signing import KeyError_, load_key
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
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def _cmd_bridge(args) -> int:
    from .daemon import run_bridge

    cfg = _load(args.config, args.set)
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
    from sim.mavlink_plant import plant_settings, run_plant

    cfg = _load(args.config, args.set)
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


def _cmd_sitl(args) -> int:
    from sim.metrics import summarize

    from .sitl import SitlError, run_sitl

    cfg = _load(args.config, args.set)
    _signing_key(args)  # fail early, with exit status 2, on a bad key file
    try:
        res = run_sitl(config=cfg, config_path=args.config, duration_s=args.duration,
                       encoder=args.encoder, velocity_source=args.velocity_source,
                       position_source=args.position_source,
                       time_mode=args.time, speedup=args.speedup, tlog_path=args.log,
                       signing_key=args.signing_key, overrides=tuple(args.set),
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
    _maybe_report(args.report, res.rows, res.columns, summary, cfg, "vesselguide sitl")
    return 0


def _load(path: str, sets=()):
    try:
        return config_mod.load(path, overrides=sets)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None


def run_sim(*, config_path: str, mode: str = "sampled", duration_s: float | None = None,
            sample_period_s: float | None = None,
            overrides=()) -> tuple[list[str], list[dict], dict]:
    """Run a scenario in process; return (columns, rows, summary)."""
    from sim.metrics import summarize
    from sim.runner import Mode, run

    cfg = _load(config_path, overrides)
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
                                  duration_s=args.duration, sample_period_s=args.sample_period,
                                  overrides=args.set)
    write_csv(args.out, cols, rows)
    write_json(args.summary, summary)
    print(human_summary(summary))
    print(f"wrote {args.out} ({len(rows)} rows) and {args.summary}")
    _maybe_report(args.report, rows, cols, summary, _load(args.config, args.set),
                  "vesselguide sim")
    return 0


def _maybe_report(out_dir, rows, cols, summary, cfg, title) -> None:
    if not out_dir:
        return
    from .report import PlotExtraMissing, write_report

    try:
        paths = write_report(rows=rows, columns=list(cols), out_dir=out_dir, summary=summary,
                             config=cfg, title=title)
    except PlotExtraMissing as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {len(paths) - 1} figures and {paths['report']}")


def _cmd_replay(args) -> int:
    import time

    from sim.metrics import summarize

    from .replay import replay, tty_progress

    cfg = _load(args.config, args.set)
    settings = _bridge_settings(cfg, args)
    t0 = time.perf_counter()
    try:
        res = replay(config=cfg, path=args.log, settings=settings,
                     encoder_given=args.encoder is not None,
                     sample_period_s=args.sample_period, progress=tty_progress())
    except FileNotFoundError:
        raise UsageError(f"{args.log}: no such log file") from None
    wall = time.perf_counter() - t0
    for note in res.notes:
        print(f"vesselguide replay: {note}", file=sys.stderr)
    sc = cfg.scenario
    summary = {}
    if res.rows:
        summary = summarize(res.rows, sc.model.unknown_names, current_ned=None, phi_u_true=None)
    cmp = res.comparison()
    summary.update(
        log=args.log, messages=res.messages, log_span_s=res.log_span_s, wall_s=wall,
        messages_per_s=res.messages / wall if wall > 0 else None,
        steps=res.counters.steps, skipped=dict(res.skipped), notes=res.notes,
        velocity_source=res.velocity_source, overrides=args.set, comparison=cmp)
    write_csv(args.out, res.columns, res.rows)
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
    if res.rows:
        print(human_summary(summary))
    print(f"wrote {args.out} ({len(res.rows)} rows) and {args.summary}")
    _maybe_report(args.report, res.rows, res.columns, summary, cfg, f"replay of {args.log}")
    if args.check:
        if not cmp["steps_recorded"]:
            print("vesselguide replay: --check: no recorded setpoints in the log", file=sys.stderr)
            return 1
        if cmp["steps_differing"] or cmp["steps_compared"] < cmp["steps_recorded"]:
            first = cmp["first_difference"]
            where = (f"first at t = {first['t_s']:.3f} s: computed {first['computed']}, "
                     f"recorded {first['recorded']}" if first else
                     f"{cmp['steps_recorded'] - cmp['steps_compared']} recorded steps were "
                     "not reproduced")
            print(f"vesselguide replay: --check failed: {where}", file=sys.stderr)
            return 1
        print(f"check: all {cmp['steps_compared']} recorded setpoints reproduced exactly")
    return 0


def _cmd_report(args) -> int:
    from .output import read_csv
    from .report import PlotExtraMissing, write_report

    cfg = _load(args.config) if args.config else None
    summary = None
    if args.summary:
        import json
        try:
            with open(args.summary, encoding="utf-8") as fh:
                summary = json.load(fh)
        except (OSError, ValueError) as exc:
            raise UsageError(f"{args.summary}: cannot read the summary: {exc}") from None
        if not isinstance(summary, dict):
            raise UsageError(f"{args.summary}: not a summary (a JSON object of figures)")
    if args.input.endswith(".tlog"):
        if cfg is None:
            raise UsageError("a tlog input needs --config to be replayed")
        from .daemon import bridge_settings
        from .replay import replay
        try:
            res = replay(config=cfg, path=args.input, settings=bridge_settings(cfg))
        except FileNotFoundError:
            raise UsageError(f"{args.input}: no such log file") from None
        rows, cols = res.rows, list(res.columns)
    else:
        try:
            cols, rows = read_csv(args.input)
        except (OSError, ValueError, StopIteration) as exc:
            raise UsageError(f"{args.input}: cannot read a run CSV: {exc}") from None
    if not rows:
        raise UsageError(f"{args.input}: no rows to plot")
    try:
        paths = write_report(rows=rows, columns=cols, out_dir=args.out, summary=summary,
                             config=cfg, title=f"vesselguide report of {args.input}")
    except PlotExtraMissing as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {len(paths) - 1} figures and {paths['report']}")
    return 0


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
