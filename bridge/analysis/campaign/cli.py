"""``vesselguide campaign``: its parser and command (bridge.cli.study_cmds delegates here)."""

from __future__ import annotations

import sys

from controller.registry import names

from .execute import run_campaign
from .plan import load_spec
from .spec import load_spec_digest


def add_parser(sub, positive_int):
    """``vesselguide campaign`` on the CLI's subparsers; returns its parser."""
    c = sub.add_parser(
        "campaign", help="robustness campaign: many runs of a scenario's variations",
        description="Run every variation of a base scenario that SPEC names (grids and "
                    "seeded random draws of current, initial state, estimates, true "
                    f"coefficients, gains; controllers {', '.join(names())}), in "
                    "chunks over local processes or a Dask cluster, resumable; writes "
                    "DIR/runs.parquet (runs.csv without pyarrow) and DIR/report.md with "
                    "figures (matplotlib).",
    )
    c.add_argument("spec", metavar="SPEC.toml", help="campaign spec, e.g. "
                                                     "configs/campaign-currents.toml")
    c.add_argument("--out-dir", dest="out", default="campaign", metavar="DIR",
                   help="output directory (default: campaign); run again to resume")
    c.add_argument("--workers", type=positive_int, metavar="N",
                   help="local worker processes (default: the CPU count)")
    c.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask cluster: scheduler address (tcp://host:8786), or "
                        "'local' for a LocalCluster of --workers processes")
    c.add_argument("--chunk-size", type=positive_int, metavar="K",
                   help="runs per chunk (default: campaign.chunk_size or 200)")
    c.add_argument("--duration", type=float, metavar="S",
                   help="SIMULATED seconds of every run (default: campaign.duration_s, else "
                        "the base's simulation.duration_s); a short one to try a spec")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the base scenario in every run (TOML value), "
                        "before the campaign's own variables; repeatable")
    c.add_argument("--no-report", action="store_true", help="only the table, no report")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    return c


def _apply_overrides(spec, duration_s, sets) -> None:
    """``--duration`` and ``--set`` on a loaded spec: every run's duration, and the
    overrides put before each run's own (so each run is still exactly its command)."""
    import math
    from dataclasses import replace

    from sim import config as config_mod

    from .spec import SpecError

    if duration_s is not None:
        if not (duration_s > 0 and math.isfinite(duration_s)):
            raise SpecError(f"--duration {duration_s:g}: must be a positive number of seconds")
        spec.duration_s = float(duration_s)
    if sets:
        try:
            config_mod.loads(spec.base_text, source=spec.base_path, overrides=sets)
        except config_mod.ConfigError as exc:
            raise SpecError(str(exc)) from None
        spec.runs[:] = [replace(r, overrides=(*sets, *r.overrides)) for r in spec.runs]


def command(args) -> int:
    """Run the ``campaign`` subcommand; SpecError becomes exit 2 in bridge.cli.study_cmds."""
    spec = load_spec(args.spec)
    if args.duration is not None or args.set:
        _apply_overrides(spec, args.duration, args.set)
    if args.chunk_size:
        spec.chunk_size = args.chunk_size
    if args.chunk_size or args.duration is not None or args.set:
        load_spec_digest(spec)
    try:
        res = run_campaign(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                           progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"vesselguide campaign: interrupted; the chunks written stay in {args.out}/chunks:"
              " run the same command again to resume", file=sys.stderr)
        return 130
    for e in res.errors:
        print(f"vesselguide campaign: {e}", file=sys.stderr)
    n = len(res.records)
    failed = sum(1 for r in res.records if r.get("status") == "failed")
    print(f"campaign: {n} runs in {res.chunks_total} chunks ({res.chunks_skipped} already "
          f"done, {res.chunks_done} run now in {res.wall_s:.1f} s); {failed} failed")
    if res.table is None:
        print(f"vesselguide campaign: {res.chunks_total - res.chunks_skipped - res.chunks_done}"
              " chunks not done: run the same command again to resume", file=sys.stderr)
        return 1
    print(f"wrote {res.table}")
    if not args.no_report:
        from bridge.analysis.campaign_report import write_report
        paths = write_report(res.records, res.out_dir, spec)
        print(f"wrote {paths['report']}" + (f" and {len(paths) - 1} figures"
                                            if len(paths) > 1 else ""))
    return 0
