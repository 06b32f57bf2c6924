"""The options several commands share: their parser pieces, and how they are applied.

Each ``*_option(s)`` function adds one option (or a group) to a subcommand's parser, with
the same help text wherever it appears; :func:`apply_path_from` turns ``--path-from`` and
``--params-file`` into ``--set`` overrides before dispatch; :func:`settings_from_args` lays
``--encoder`` and the ``--*-source`` options over the config's ``[bridge]`` section.

One meaning per flag name across commands: ``--out`` is always a file (a run CSV for
sim, sitl, replay and bridge; JSON for bench; TOML for calibrate), ``--out-dir`` a
folder (report, campaign), ``--summary`` a summary JSON, ``--log`` a tlog; the scenario
file is always a positional argument. The spellings of the last release
(``report --out DIR``, ``campaign --out DIR``, ``bridge --state-csv``, ``replay`` and
``report --config``) still work for one release, each with a one-line message
(:func:`deprecated_option`).
"""

from __future__ import annotations

import argparse

from bridge.cli.runs import UsageError
from sim import config as config_mod
from sim.wire import codecs as codecs_mod

#: the --encoder choices: the names of sim.wire.codecs.SETPOINT_CODECS
ENCODERS = codecs_mod.ENCODER_NAMES


class _Deprecated(argparse.Action):
    """An old spelling: stores like the new one and says, once, on stderr, what it is now."""

    def __init__(self, option_strings, dest, new: str = "", why: str = "", **kw):
        self.new, self.why = new, why
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        import sys

        setattr(namespace, self.dest, values)
        print(f"{parser.prog}: {option_string} is deprecated{self.why}: use {self.new} "
              f"(the old spelling works until the next release)", file=sys.stderr)


def deprecated_option(p, old: str, new: str, dest: str, why: str = "",
                      metavar: str | None = None) -> None:
    """Accept ``old`` as a hidden, deprecated spelling of ``new`` (same ``dest``)."""
    p.add_argument(old, dest=dest, action=_Deprecated, new=new, why=why,
                   metavar=metavar, help=argparse.SUPPRESS, default=argparse.SUPPRESS)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (a UsageError: exit status 2)."""

    def error(self, message: str):  # one line, not usage + message
        raise UsageError(f"{self.prog}: {message} (see --help)")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number: {text!r}")
    return v


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1: {text!r}")
    return v


def settings_from_args(cfg, args):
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


def config_positional(args, usage: str, required: bool = True) -> str | None:
    """The scenario from the positional CONFIG or the deprecated ``--config`` (not both
    different); UsageError naming the usage if required and absent."""
    flag = getattr(args, "config_flag", None)
    if flag and args.config and flag != args.config:
        raise UsageError(f"two scenarios given: CONFIG {args.config} and --config {flag}")
    config = args.config or flag
    if required and not config:
        raise UsageError(f"{usage}: the scenario file (CONFIG) is missing")
    return config


def controller_option(p, extra: tuple[str, ...] = (), extra_help: str = "") -> None:
    """``--controller NAME``; ``extra``: names beyond the registry's (sitl: autopilot)."""
    from controller.registry import DEFAULT, names
    p.add_argument("--controller", choices=names() + extra, metavar="NAME",
                   help=f"the controller ({', '.join(names() + extra)}; "
                        "controller/registry.py): "
                        "adaptive is the paper's law, oracle the same backstepping given the "
                        "true current and damping, pid the tuned baseline of "
                        "controller/baselines.py" + extra_help + "; overrides [controller] "
                        f"type (default {DEFAULT})")


def sim_duration_option(p) -> None:
    p.add_argument("--duration", type=positive_float, metavar="S",
                   help="SIMULATED seconds (vehicle time, not wall-clock time; default: "
                        "simulation.duration_s of the config)")


def time_options(p) -> None:
    p.add_argument("--time", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (default): the plant waits for each setpoint (deterministic, "
                        "as fast as the machine allows); realtime: paced by the wall clock")
    p.add_argument("--speedup", type=positive_float, default=None, metavar="F",
                   help="with --time realtime only: simulated seconds per wall second "
                        "(default 1)")


def run_output_options(p, csv_default: str, json_default: str) -> None:
    p.add_argument("--out", default=csv_default, metavar="CSV",
                   help=f"the run CSV (default: {csv_default})")
    p.add_argument("--summary", default=json_default, metavar="JSON",
                   help=f"default: {json_default}")
    p.add_argument("--sample-period", type=positive_float, metavar="S",
                   help="output row period (default: simulation.sample_period_s, 1 s)")
    p.add_argument("--report", metavar="DIR", help="also write figures and report.md to DIR")


def bridge_options(b) -> None:
    b.add_argument("--encoder", choices=ENCODERS,
                   help="setpoint message (default: [bridge] encoder or manual_control)")
    b.add_argument("--velocity-source", choices=("water", "ground", "observer"),
                   help="water: DEBUG_VECT VEL_WATER; ground: J^T(v_ground - vc_hat) (for "
                        "comparison); observer: an EKF on GNSS, heading and the applied "
                        "wrench ([observer]); default: [bridge] velocity_source or water, "
                        "switching to observer when no VEL_WATER arrives")
    b.add_argument("--position-source", choices=("local", "global"),
                   help="LOCAL_POSITION_NED or GLOBAL_POSITION_INT (default: local)")


def vehicle_options(b) -> None:
    from bridge.core.autopilot import MODE_NAMES
    b.add_argument("--arm", action="store_true",
                   help="ArduPilot: arm the vehicle once at the start, as soon as its position "
                        "is trusted (GNSS fix, EKF with an absolute position); for SITL and "
                        "tests; by default the bridge never arms and waits for the operator")
    b.add_argument("--mode", choices=sorted(MODE_NAMES), metavar="NAME",
                   help="ArduPilot: select this mode once at the start, and command only while "
                        "in it (default: wait for the operator to select MANUAL)")


def set_option(p) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (TOML syntax), e.g. "
                        "--set controller.K2=[150,150,150]; repeatable")


def path_from_option(p, mission: bool = True, replay: bool = False) -> None:
    what = ("; 'mission': the mission as the recorded bridge downloaded it (read from the "
            "log, applied at the step it was)" if replay else
            "; 'mission': download the vehicle's mission" if mission else "")
    p.add_argument("--path-from", metavar="mission|FILE" if mission or replay else "FILE",
                   help="follow a mission instead of [path]: a QGroundControl .plan, a QGC WPL "
                        "110 .waypoints file or a lat,lon[,speed] .csv, converted about "
                        "[origin]" + what)


def params_file_option(p) -> None:
    p.add_argument("--params-file", metavar="FILE",
                   help="the bridge's parameters (VG_*): read on start if present, written "
                        "on every change accepted from the ground station")


def apply_path_from(args) -> None:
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


def signing_option(p) -> None:
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: a 32-byte key, or a passphrase (SHA-256 as MAVProxy "
                        "does); the file must not be readable by others. With a key only "
                        "signed packets are accepted.")

