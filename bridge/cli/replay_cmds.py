"""The ``replay`` command: a recorded tlog through the bridge's own decoding and control
path (:mod:`bridge.replay`), its CSV and summary, and with ``--check`` the verdict on
whether the recorded setpoints were reproduced.
"""

from __future__ import annotations

import sys

from bridge.cli.options import (
    bridge_options,
    config_positional,
    controller_option,
    deprecated_option,
    path_from_option,
    run_output_options,
    set_option,
    settings_from_args,
)
from bridge.cli.report_cmds import maybe_report
from bridge.cli.runs import UsageError, load_config
from bridge.replay.verdict import check_verdict, recorded_config_hint
from sim.output import human_summary, write_json


def add_parser(sub) -> None:
    """Add ``replay`` to the CLI's subparsers."""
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
    r.add_argument("config", nargs="?", metavar="CONFIG",
                   help="scenario file (TOML): the one the log was recorded with")
    deprecated_option(r, "--config", "replay LOG CONFIG", "config_flag",
                      " (the scenario is a positional argument in every command)",
                      metavar="CONFIG")
    run_output_options(r, "replay.csv", "replay_summary.json")
    r.add_argument("--check", action="store_true",
                   help="exit 1 unless every recorded setpoint is reproduced exactly (with "
                        "the controller that recorded them: another controller's setpoints "
                        "differ, and the verdict says so)")
    controller_option(r)
    set_option(r)
    bridge_options(r)
    path_from_option(r, replay=True)
    r.set_defaults(func=_cmd_replay)


def _run_summary_of(log: str) -> dict | None:
    """The summary sitl wrote beside this log (one whose ``tlog`` names it), if any."""
    import json
    from pathlib import Path

    p = Path(log)
    for name in ("summary.json", f"{p.stem}.json", f"{p.stem}_summary.json"):
        cand = p.with_name(name)
        try:
            s = json.loads(cand.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(s, dict) and isinstance(s.get("tlog"), str) and \
                Path(s["tlog"]).name == p.name:
            return s
    return None


def _cmd_replay(args) -> int:
    import time

    from bridge.replay.player import ReplayInputError, replay, tty_progress
    from sim.output import CsvRowStream
    from sim.runner import columns

    args.config = config_positional(args, "replay LOG.tlog CONFIG")
    cfg = load_config(args.config, args.set, args.controller)
    settings = settings_from_args(cfg, args)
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
    maybe_report(args.report, res.rows, res.columns, summary, cfg, f"replay of {args.log}")
    if args.check:
        rc, out, err = check_verdict(cmp, cfg.scenario.controller_type,
                                     load_config(args.config, args.set).scenario.controller_type)
        if rc:
            hint = recorded_config_hint(_run_summary_of(args.log), args.config, args.set)
            err += [hint] if hint else []
        for line in out:
            print(line)
        for line in err:
            print(line, file=sys.stderr)
        return rc
    return 0
