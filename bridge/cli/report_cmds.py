"""The ``report`` command (figures and report.md from a run CSV or a tlog), and the
``--report DIR`` option of sim, sitl and replay (:func:`maybe_report`).
"""

from __future__ import annotations

import sys

from bridge.cli.runs import UsageError, load_config


def add_parser(sub) -> None:
    """Add ``report`` to the CLI's subparsers."""
    rp = sub.add_parser(
        "report", help="figures (the paper's Fig. 2-5 and more) and report.md from a run",
        description="INPUT is a run CSV (from sim, sitl or replay) or a tlog (replayed first, "
                    "which needs --config). Needs the plot extra (matplotlib).",
    )
    from bridge.cli.options import deprecated_option

    rp.add_argument("input", metavar="INPUT", help="run.csv or LOG.tlog")
    rp.add_argument("config", nargs="?", metavar="CONFIG",
                    help="scenario file: draws the whole path, the true current and "
                         "parameters, the actuator limits (default: the config the summary "
                         "records, with its --set overrides, if it describes the run)")
    rp.add_argument("--out-dir", dest="out", metavar="DIR",
                    help="the folder for the figures and report.md (required)")
    deprecated_option(rp, "--out", "--out-dir DIR", "out",
                      " (--out is a file in every other command)", metavar="DIR")
    deprecated_option(rp, "--config", "report INPUT CONFIG", "config_flag",
                      " (the scenario is a positional argument in every command)",
                      metavar="CONFIG")
    rp.add_argument("--summary", metavar="JSON",
                    help="summary.json to tabulate (default: summary.json beside a run CSV, "
                         "if there is one)")
    rp.set_defaults(func=_cmd_report)


def maybe_report(out_dir, rows, cols, summary, cfg, title) -> None:
    """The ``--report DIR`` of sim, sitl and replay: figures and report.md of a run.

    Parameters: ``out_dir`` (None: nothing to do), the run's ``rows`` and ``cols``, its
    ``summary`` and config ``cfg``, the page's ``title``. Raises UsageError without the
    plot extra."""
    if not out_dir:
        return
    from bridge.analysis.report import PlotExtraMissing, write_report

    skipped: dict[str, str] = {}
    try:
        paths = write_report(rows=rows, columns=list(cols), out_dir=out_dir, summary=summary,
                             config=cfg, title=title, skipped=skipped)
    except PlotExtraMissing as exc:
        raise UsageError(str(exc)) from None
    say_report(paths, skipped, "vesselguide")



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


def _report_config(args, summary: dict | None, summary_path: str | None, rows=None,
                   cols=None):
    """--config, else the config the summary records (said on stderr), else None (said).

    With the rows of a run CSV, a config that does not describe them (other estimated
    terms, another path) is refused naming both sides: an error for --config, not used
    for a recorded one."""
    from pathlib import Path

    from bridge.analysis.report import config_mismatch

    def checked(cfg, where: str, given: bool):
        why = config_mismatch(cfg, rows, cols) if rows else None
        if why is None:
            return cfg
        if given:
            raise UsageError(f"{args.input} and {where} are not the same scenario: {why}")
        print(f"vesselguide report: {where} is not this run's scenario ({why}): not used; "
              "give CONFIG", file=sys.stderr)
        return None

    if args.config:
        return checked(load_config(args.config), f"CONFIG {args.config}", True)
    named = summary.get("config") if summary else None
    if isinstance(named, str) and named:
        sets = [x for x in summary.get("overrides") or [] if isinstance(x, str)]
        candidates = [Path(named)]
        if not Path(named).is_absolute() and summary_path:
            candidates.append(Path(summary_path).resolve().parent / named)
        for cand in candidates:
            if cand.is_file():
                cfg = checked(load_config(str(cand), sets),
                              f"the config {cand} (recorded in {summary_path})", False)
                if cfg is not None:
                    print(f"vesselguide report: config {cand} (recorded in {summary_path})"
                          + (f" with --set {' '.join(sets)}" if sets else ""),
                          file=sys.stderr)
                return cfg
        print(f"vesselguide report: {summary_path} names the config {named}, which is not "
              "there: the figures lack the whole path, the true current and the relative "
              "parameter errors (give CONFIG)", file=sys.stderr)
        return None
    print("vesselguide report: no CONFIG (and no summary naming one): the figures lack the "
          "whole path, the true current and the relative parameter errors", file=sys.stderr)
    return None


def _summary_beside(csv_path: str) -> list[str]:
    """Where sim, sitl and replay put a run's summary: STEM.json, STEM_summary.json (replay:
    replay.csv, replay_summary.json), summary.json (sim and sitl's default)."""
    from pathlib import Path

    p = Path(csv_path)
    names = (f"{p.stem}.json", f"{p.stem}_summary.json", "summary.json")
    return [str(p.with_name(n)) for n in dict.fromkeys(names) if p.with_name(n).is_file()]


def _cmd_report(args) -> int:
    from pathlib import Path

    from bridge.analysis.report import PlotExtraMissing, summary_mismatch, write_report
    from bridge.cli.options import config_positional
    from sim.output import read_csv

    if not getattr(args, "out", None):
        raise UsageError("report: the following arguments are required: --out-dir DIR")
    args.config = config_positional(args, "report INPUT CONFIG", required=False)

    summary_path = args.summary
    summary = _read_summary(summary_path) if summary_path else None
    is_tlog = args.input.endswith(".tlog")
    if is_tlog:
        if args.config is None and not (summary and summary.get("config")):
            raise UsageError("a tlog input needs its CONFIG (report LOG.tlog CONFIG, or a "
                             "--summary naming one) to be replayed")
        if not Path(args.input).is_file():
            raise UsageError(f"{args.input}: no such log file")
        cfg = _report_config(args, summary, summary_path)
        if cfg is None:
            raise UsageError("a tlog input needs its CONFIG (report LOG.tlog CONFIG) to be "
                             "replayed")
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
        if summary is not None and rows:
            why = summary_mismatch(summary, rows)
            if why is not None:
                raise UsageError(f"--summary {summary_path} is not the summary of "
                                 f"{args.input}: {why}")
        elif rows:  # sim, sitl and replay write a summary beside the CSV: the one that fits
            for cand in _summary_beside(args.input):
                found = _read_summary(cand)
                why = summary_mismatch(found, rows)
                if why is None:
                    summary, summary_path = found, cand
                    break
                print(f"vesselguide report: {cand} is not the summary of {args.input} "
                      f"({why}): not used", file=sys.stderr)
        cfg = _report_config(args, summary, summary_path, rows, cols)
    if not rows:
        raise UsageError(f"{args.input}: no rows to plot")
    skipped: dict[str, str] = {}
    try:
        paths = write_report(rows=rows, columns=cols, out_dir=args.out, summary=summary,
                             config=cfg, title=f"vesselguide report of {args.input}",
                             skipped=skipped)
    except PlotExtraMissing as exc:
        raise UsageError(str(exc)) from None
    say_report(paths, skipped, "vesselguide report")
    return 0


def say_report(paths, skipped, who: str) -> None:
    """Say what a report wrote (``paths``) and which figures it skipped and why."""
    for name, why in skipped.items():
        print(f"{who}: {name}.png not drawn: {why}", file=sys.stderr)
    print(f"wrote {len(paths) - 1} figures ({paths['report'].parent}/*.png) and "
          f"{paths['report']}")
