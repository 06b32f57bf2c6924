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
    return p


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
