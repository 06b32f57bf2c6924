"""The measuring commands: ``bench`` (``python -m benchmarks`` in a child process),
``campaign`` (:mod:`bridge.analysis.campaign`) and ``calibrate``
(:mod:`bridge.sitl.calibrate`); the last two define their own options, added here.
"""

from __future__ import annotations

import sys

from bridge.cli.options import deprecated_option, positive_int
from bridge.cli.runs import UsageError
from sim import config as config_mod


def add_parsers(sub) -> None:
    """Add ``bench``, ``campaign`` and ``calibrate`` to the CLI's subparsers."""
    be = sub.add_parser(
        "bench", help="speed and control-quality benchmarks (python -m benchmarks)",
        description="Speed of the controller, the simulation, SITL, the bridge, replay and "
                    "campaigns, issue 24's figures as ratios against anchors measured in the "
                    "same run (the Python Vehicle Simulator's supply-vessel step, one "
                    "whole-process sim, and benchmarks/perf_link.py's when present), and "
                    "control quality against baselines; prints tables and writes a JSON file.",
    )
    be.add_argument("--quick", action="store_true", help="small sizes, well under a minute")
    be.add_argument("--out", metavar="JSON",
                    help="default: benchmarks/results.json for a full run (which also rewrites "
                         "the generated section of docs/results.md), out/bench-quick.json "
                         "with --quick")
    be.add_argument("--ratios", action="store_true",
                    help="issue 24's figures only, each a ratio against its anchor measured in "
                         "the same run (controller and plant steps, campaign, lockstep SITL, "
                         "replay, peak RSS, latency with files on); minutes, not the suite")
    be.add_argument("--campaign-runs", type=positive_int, metavar="N",
                    help="with --ratios: the campaign's runs (default 10 000, quick 1000); "
                         "fewer and the 10 000 × 600 s figure is extrapolated, and says so")
    be.add_argument("--write-results", action="store_true",
                    help="with --ratios: rewrite the ratios' table in docs/results.md")
    be.set_defaults(func=_cmd_bench)

    from bridge.analysis.campaign import add_parser as add_campaign_parser
    cp = add_campaign_parser(sub, positive_int)
    cp.set_defaults(func=_cmd_campaign)
    deprecated_option(cp, "--out", "--out-dir DIR", "out",
                      " (--out is a file in every other command)", metavar="DIR")
    from bridge.sitl.calibrate import add_parser as add_calibrate_parser
    add_calibrate_parser(sub).set_defaults(func=_cmd_calibrate)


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

    if (args.campaign_runs is not None or args.write_results) and not args.ratios:
        raise UsageError("bench: --campaign-runs and --write-results go with --ratios")
    argv = (["--quick"] if args.quick else []) + (["--out", args.out] if args.out else []) \
        + (["--ratios"] if args.ratios else []) + (["--write-results"] if args.write_results
                                                   else []) \
        + ([f"--campaign-runs={args.campaign_runs}"] if args.campaign_runs else [])
    return subprocess.call([sys.executable, "-m", "benchmarks", *argv])
