"""What a campaign spec is: its runs, its errors, its controllers, its digest.

:class:`Spec` (the parsed ``[campaign]`` table and the planned :class:`Run` list),
:class:`SpecError` (one line naming the key), :data:`CONTROLLERS` (every controller of
:mod:`controller.registry` with the engine it runs on: "batch" for those with a
vectorised form, through :mod:`sim.batch`, "scalar" for the others, through
:mod:`sim.runner`), :func:`rerun_command` (the ``vesselguide sim`` command of one run)
and the spec's digest (:func:`load_spec_digest`).
"""

from __future__ import annotations

import hashlib
import json
import math
import shlex
from dataclasses import dataclass, field

from controller.registry import entry, names

#: Controllers a campaign can compare, from the registry: engine "batch" for those with a
#: vectorised form (controller.registry.Entry.vectorised: adaptive, oracle, fixed — the
#: adaptive law, its variant realised by --set overrides of the scenario), "scalar" for the
#: others (pid, los, any tracker registered there), run with the registry's controller.
CONTROLLERS = {n: "batch" if entry(n).vectorised else "scalar" for n in names()}
DEFAULT_CHUNK = 200
DIVERGED_POS_ERR_M = 1000.0  # a run whose path error ever exceeds this has diverged


class SpecError(Exception):
    """A bad campaign spec, phrased as one line naming the key."""


@dataclass(frozen=True)
class Run:
    run_id: int
    case: int
    controller: str
    seed: int
    draws: dict
    overrides: tuple[str, ...]


@dataclass
class Spec:
    path: str
    base_path: str
    base_text: str
    seed: int
    controllers: tuple[str, ...]
    duration_s: float | None
    chunk_size: int
    diverged_pos_err_m: float
    runs: list[Run] = field(default_factory=list)
    digest: str = ""


def _fail(key: str, msg: str, src: str) -> SpecError:
    return SpecError(f"{src}: {key}: {msg}")


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def rerun_command(spec: Spec, run: Run) -> str:
    """The ``vesselguide sim`` command that runs ``run`` alone."""
    args = ["vesselguide", "sim", spec.base_path]
    if spec.duration_s is not None:
        args += ["--duration", repr(spec.duration_s)]
    if not entry(run.controller).vectorised:
        args += ["--controller", run.controller]
    for o in run.overrides:
        args += ["--set", o]
    return shlex.join(args)


def load_spec_digest(spec: Spec) -> None:
    """Recompute the digest after a change of chunking (chunks of another size differ)."""
    h = hashlib.sha256()
    h.update(spec.base_text.encode())
    h.update(json.dumps([spec.duration_s, spec.chunk_size, spec.diverged_pos_err_m,
                         [(r.controller, r.overrides) for r in spec.runs]]).encode())
    spec.digest = h.hexdigest()[:16]
