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
    rp.add_argument("input", metavar="INPUT", help="run.csv or LOG.tlog")
    rp.add_argument("--out", required=True, metavar="DIR")
    rp.add_argument("--config", help="scenario file: draws the whole path, the true current "
                                     "and parameters, the actuator limits (default: the "
                                     "config the summary records, with its --set overrides)")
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
    say_report(paths, skipped, "vesselguide report")
    return 0


def _same_run(summary: dict, rows: list[dict]) -> bool:
    """Whether a summary found beside a CSV describes it (same duration)."""
    d = summary.get("duration_s")
    t0, t1 = rows[0].get("t"), rows[-1].get("t")
    return (isinstance(d, (int, float)) and t0 is not None and t1 is not None
            and abs(d - (t1 - t0)) < 1e-6)


def say_report(paths, skipped, who: str) -> None:
    """Say what a report wrote (``paths``) and which figures it skipped and why."""
    for name, why in skipped.items():
        print(f"{who}: {name}.png not drawn: {why}", file=sys.stderr)
    print(f"wrote {len(paths) - 1} figures ({paths['report'].parent}/*.png) and "
          f"{paths['report']}")
