"""Robustness campaigns: many variations of one scenario, run in chunks, resumable.

A campaign spec (TOML) names a base scenario file and what varies::

    [campaign]
    base = "paper.toml"            # relative to the spec file
    seed = 14                      # the random draws' seed
    draws = 1                      # random draws per grid point
    controllers = ["adaptive", "oracle", "pid"]
    duration_s = 600.0             # default: the base's simulation.duration_s
    chunk_size = 200               # runs per chunk (one file each)

    [grid]                         # the cartesian product of these
    current_speed_m_s = {start = 0.0, stop = 2.0, num = 9}
    current_direction_deg = {start = 0.0, stop = 360.0, num = 12, endpoint = false}
    estimate_error_pct = [30.0]

    [random]                       # drawn per run: {uniform = [lo, hi]}, {normal = [mean, std]}
    "initial.x_m" = {uniform = [25.0, 35.0]}
    "damping_scale.Y_|v|v" = {normal = [1.0, 0.1]}

Variables: ``current_speed_m_s`` and ``current_direction_deg`` (the direction the water
flows towards, clockwise from north); ``estimate_error_pct`` (v̂_c(0) and every φ̂_j(0)
set to (1 − p/100) × the truth); ``damping_scale.<term>`` (the true coefficient times
a factor: model error) and ``damping.<term>`` (its value); any number or list of the
base file by its dotted key (``initial.x_m``, ``controller.K2``, ``controller.Gamma."N_|r|r"``…).
Every variable becomes ``--set`` overrides of the base file, so each run is exactly
``vesselguide sim BASE --set …`` (the ``command`` column; :func:`rerun_command`).

Controllers (:data:`CONTROLLERS`): every name of :mod:`controller.registry` —
``adaptive`` (the base file's), ``oracle`` (the same backstepping given the true current
and coefficients, adaptation off: Σ = 0, Γ = 0), ``fixed`` (adaptation off from the base's
estimates), ``pid`` (:mod:`controller.baselines`, tuned gains), ``los``
(:mod:`controller.los`). Every case is run with every controller (paired comparison).
The controllers whose registry entry has a vectorised form (adaptive, oracle, fixed) go
through :mod:`sim.batch` (vectorised, grouped by structure); the rest, and anything the
batch engine does not support, through the scalar runner.

Execution: chunks of runs over local worker processes (default) or a Dask cluster;
each finished chunk is written atomically to ``DIR/chunks/``; a campaign started again
with the same spec and ``--out`` skips the chunks already there; a failing run is
recorded (``status = failed``, ``error``), never stops the rest. At the end the chunks
are combined into ``DIR/runs.parquet`` (``runs.csv`` without pyarrow).

The package, by step:

``spec``
    :class:`Spec`, :class:`Run`, :class:`SpecError`, :data:`CONTROLLERS`, the digest and
    :func:`rerun_command`.
``draws``
    Grid values, random laws, each case as ``--set`` overrides, the run plan.
``plan``
    :func:`load_spec`: read a spec, check every key, plan the runs.
``chunk``
    :func:`run_chunk`: one chunk's runs, in a worker (batch or scalar engine).
``execute``
    :func:`run_campaign`: chunks over processes or Dask, resume, combine.
``table``
    :func:`write_table` and :func:`read_table` (runs.parquet or runs.csv).
``cli``
    :func:`add_parser` and :func:`command` for ``vesselguide campaign``.
"""

from .chunk import flat_summary, run_chunk
from .cli import add_parser, command
from .draws import SPECIAL, case_overrides
from .execute import Outcome, Progress, chunk_tasks, run_campaign
from .plan import load_spec
from .spec import (
    CONTROLLERS,
    DEFAULT_CHUNK,
    DIVERGED_POS_ERR_M,
    Run,
    Spec,
    SpecError,
    load_spec_digest,
    rerun_command,
)
from .table import read_table, write_table

__all__ = [
    "CONTROLLERS", "DEFAULT_CHUNK", "DIVERGED_POS_ERR_M", "SPECIAL", "Outcome", "Progress",
    "Run", "Spec", "SpecError", "add_parser", "case_overrides", "chunk_tasks", "command",
    "flat_summary", "load_spec", "load_spec_digest", "read_table", "rerun_command",
    "run_campaign", "run_chunk", "write_table",
]
