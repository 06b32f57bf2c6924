"""The ``vesselguide`` command line: the top-level parser, and the dispatch to the command
families' handlers, each a thin layer over keyword-only ``run_*`` functions.

The subcommands' parsers live with their handlers, one module per family
(:mod:`bridge.cli.run_cmds`, :mod:`~bridge.cli.replay_cmds`, :mod:`~bridge.cli.report_cmds`,
:mod:`~bridge.cli.study_cmds`, :mod:`~bridge.cli.config_cmds`); the options they share in
:mod:`bridge.cli.options`. ``vesselguide --version`` prints the installed version.

Exit status: 0 success, 1 a run that failed, 2 bad usage or bad configuration (one
line on stderr, never a traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bridge.cli import config_cmds, replay_cmds, report_cmds, run_cmds, study_cmds
from bridge.cli.options import ENCODERS, Parser, apply_path_from  # noqa: F401  (ENCODERS: API)
from bridge.cli.runs import UsageError, load_config, run_sim  # noqa: F401  (run_sim: the API)

EXIT_USAGE = 2


def version() -> str:
    """The installed distribution's version (pyproject.toml's, for an editable install)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("vesselguide")
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The whole command line: every subcommand, in the order ``--help`` lists them."""
    p = Parser(
        prog="vesselguide",
        description="Adaptive path-following for fully-actuated surface vessels "
                    "(Almeida, Silvestre & Pascoal 2007), in process or over MAVLink.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    run_cmds.add_parsers(sub)      # sim, bridge, plant, sitl
    replay_cmds.add_parser(sub)    # replay
    report_cmds.add_parser(sub)    # report
    study_cmds.add_parsers(sub)    # bench, campaign, calibrate
    config_cmds.add_parser(sub)    # config show, config check
    return p


def _parse(parser, argv):
    """parse_args, but CONFIG after the options (``report run.csv --out-dir d CONFIG``) is
    taken as the optional CONFIG of replay and report (argparse leaves an optional
    positional behind options unmatched)."""
    args, extra = parser.parse_known_args(argv)
    if (len(extra) == 1 and not extra[0].startswith("-") and hasattr(args, "config")
            and getattr(args, "command", None) in ("replay", "report") and args.config is None):
        args.config = extra[0]
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``vesselguide`` with ``argv`` (default: ``sys.argv[1:]``); return the exit
    status (0, 1 a run failed, 2 bad usage: one line on stderr; 130 on Ctrl-C)."""
    parser = build_parser()
    try:
        args = _parse(parser, argv)
        apply_path_from(args)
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
