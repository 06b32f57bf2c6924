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

Controllers (:data:`CONTROLLERS`): ``adaptive`` (the base file's), ``oracle`` (the same
backstepping given the true current and coefficients, adaptation off: Σ = 0, Γ = 0),
``fixed`` (adaptation off from the base's estimates) and ``pid``
(:mod:`controller.baselines`, tuned gains). Every case is run with every controller
(paired comparison). Adaptive, oracle and fixed runs go through :mod:`sim.batch`
(vectorised, grouped by structure); the rest, and anything the batch engine does not
support, through the scalar runner.

Execution: chunks of runs over local worker processes (default) or a Dask cluster;
each finished chunk is written atomically to ``DIR/chunks/``; a campaign started again
with the same spec and ``--out`` skips the chunks already there; a failing run is
recorded (``status = failed``, ``error``), never stops the rest. At the end the chunks
are combined into ``DIR/runs.parquet`` (``runs.csv`` without pyarrow).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import shlex
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller.registry import names as registry_names
from sim import config as config_mod
from sim.output import atomic_write

#: Controllers a campaign can compare; engine "batch" runs through sim.batch (the
#: adaptive law, with adaptation off and the estimates set by --set overrides for oracle
#: and fixed), "scalar" through sim.runner with the registry's controller of that name
#: (controller/registry.py: pid, and any controller registered there).
BATCH_CONTROLLERS = ("adaptive", "oracle", "fixed")
CONTROLLERS = {**{c: "batch" for c in BATCH_CONTROLLERS},
               **{c: "scalar" for c in registry_names() if c not in BATCH_CONTROLLERS}}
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


# ---- spec parsing ----------------------------------------------------------------------

def _fail(key: str, msg: str, src: str) -> SpecError:
    return SpecError(f"{src}: {key}: {msg}")


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _grid_values(key: str, v, src: str) -> list:
    if isinstance(v, dict):
        extra = sorted(set(v) - {"start", "stop", "num", "endpoint"})
        if extra:
            raise _fail(f"grid.{key}.{extra[0]}", "unknown key (start, stop, num, endpoint)",
                        src)
        for k in ("start", "stop"):
            if not _num(v.get(k)):
                raise _fail(f"grid.{key}.{k}", "must be a number", src)
        num = v.get("num")
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise _fail(f"grid.{key}.num", "must be a whole number ≥ 1", src)
        endpoint = v.get("endpoint", True)
        if not isinstance(endpoint, bool):
            raise _fail(f"grid.{key}.endpoint", "must be true or false", src)
        return [float(x) for x in np.linspace(v["start"], v["stop"], num, endpoint=endpoint)]
    if not isinstance(v, list) or not v:
        raise _fail(f"grid.{key}", "must be a non-empty list of values or "
                                   "{start, stop, num}", src)
    for x in v:
        if not (_num(x) or (isinstance(x, list) and all(_num(y) for y in x))):
            raise _fail(f"grid.{key}", f"values must be numbers or lists of numbers, got {x!r}",
                        src)
    return list(v)


def _random_law(key: str, v, src: str) -> tuple[str, float, float]:
    if not isinstance(v, dict) or len(v) != 1 or next(iter(v)) not in ("uniform", "normal"):
        raise _fail(f"random.{key}", "must be {uniform = [low, high]} or "
                                     "{normal = [mean, std]}", src)
    law, args = next(iter(v.items()))
    if not (isinstance(args, list) and len(args) == 2 and all(_num(a) for a in args)):
        raise _fail(f"random.{key}.{law}", "must be two numbers", src)
    a, b = float(args[0]), float(args[1])
    if law == "uniform" and not a <= b:
        raise _fail(f"random.{key}.uniform", "needs low ≤ high", src)
    if law == "normal" and not b >= 0.0:
        raise _fail(f"random.{key}.normal", "needs std ≥ 0", src)
    return law, a, b


SPECIAL = ("current_speed_m_s", "current_direction_deg", "estimate_error_pct")


def _check_variable(key: str, where: str, base_data: dict, unknown: Sequence[str],
                    terms: Sequence[str], src: str) -> None:
    if key in SPECIAL:
        return
    head, _, rest = key.partition(".")
    if head in ("damping_scale", "damping"):
        if rest.strip('"') not in terms:
            raise _fail(f"{where}.{key}", f"not a damping term of the base "
                                          f"({', '.join(terms)})", src)
        return
    if head == "plant":
        raise _fail(f"{where}.{key}", "the in-process simulation has no [plant] settings "
                                      "(sensor noise, links): not a campaign variable", src)
    if head == "campaign":
        raise _fail(f"{where}.{key}", "not a variable", src)
    node = base_data
    parts = [p.strip('"') for p in key.split(".")]
    for p in parts[:-1]:
        node = node.get(p) if isinstance(node, dict) else None
        if node is None:
            break
    known_optional = {"heading_offset_deg", "center_north_m", "center_east_m", "u_m_s",
                      "v_m_s", "r_deg_s", "vc_hat_max_m_s", "gamma0_m", "rate_hz",
                      "plant_rate_hz", "duration_s", "sample_period_s"}
    if not isinstance(node, dict) or (parts[-1] not in node and parts[-1] not in known_optional):
        raise _fail(f"{where}.{key}", "not a variable: neither a campaign variable "
                                      f"({', '.join(SPECIAL)}, damping_scale.<term>, "
                                      "damping.<term>) nor a key of the base file", src)


def _fmt(v) -> str:
    """A TOML value that reads back as exactly ``v``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_fmt(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot format {v!r}")


def _key(k: str) -> str:
    """A dotted key with each part quoted when TOML needs it (damping names have '|')."""
    return ".".join(p if p.replace("_", "").isalnum() else json.dumps(p)
                    for p in (q.strip('"') for q in k.split(".")))


def case_overrides(values: dict, base_data: dict, controller: str) -> list[str]:
    """The ``--set`` overrides of one case (variable values) for one controller."""
    out: list[str] = []
    cur = base_data["current"]
    vc = (float(cur["north_m_s"]), float(cur["east_m_s"]))
    if "current_speed_m_s" in values or "current_direction_deg" in values:
        speed = values.get("current_speed_m_s", math.hypot(*vc))
        direction = math.radians(values.get("current_direction_deg",
                                            math.degrees(math.atan2(vc[1], vc[0]))))
        vc = (speed * math.cos(direction), speed * math.sin(direction))
        out += [f"current.north_m_s={_fmt(vc[0])}", f"current.east_m_s={_fmt(vc[1])}"]
    damping = [dict(t) for t in base_data["vessel"]["damping"]]
    changed = False
    for k, v in values.items():
        head, _, name = k.partition(".")
        name = name.strip('"')
        if head in ("damping_scale", "damping"):
            for t in damping:
                if t["name"] == name:
                    t["coefficient"] = float(t["coefficient"]) * v if head == "damping_scale" \
                        else float(v)
                    changed = True
    if changed:
        out.append("vessel.damping=" + _fmt(damping))
    for k, v in values.items():
        if k in SPECIAL or k.partition(".")[0] in ("damping_scale", "damping"):
            continue
        out.append(f"{_key(k)}={_fmt(v)}")
    unknown = [t for t in damping if not t.get("known", False)]
    if controller == "oracle":
        err = 0.0
    else:
        err = values.get("estimate_error_pct")
    if err is not None:
        f = 1.0 - err / 100.0
        out += [f"initial.estimates.vc_hat_north_m_s={_fmt(f * vc[0])}",
                f"initial.estimates.vc_hat_east_m_s={_fmt(f * vc[1])}"]
        out += [f"initial.estimates.phi_hat.{_key(t['name'])}="
                f"{_fmt(f * float(t['coefficient']))}" for t in unknown]
    if controller in ("oracle", "fixed"):
        out.append("controller.Sigma1=[0.0, 0.0]")
        out += [f"controller.Gamma.{_key(t['name'])}=0.0" for t in unknown]
    return out


def load_spec(path: str | os.PathLike) -> Spec:
    """Read a campaign spec and plan its runs. Raises SpecError (one line) on any problem."""
    src = str(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise SpecError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"{src}: not valid TOML: {exc}") from None
    extra = sorted(set(data) - {"campaign", "grid", "random"})
    if extra:
        raise _fail(extra[0], "unknown section (campaign, grid, random)", src)
    camp = data.get("campaign")
    if not isinstance(camp, dict):
        raise _fail("campaign", "missing table", src)
    allowed = {"base", "seed", "draws", "controllers", "duration_s", "chunk_size",
               "diverged_pos_err_m"}
    extra = sorted(set(camp) - allowed)
    if extra:
        raise _fail(f"campaign.{extra[0]}", "unknown key", src)
    base = camp.get("base")
    if not isinstance(base, str):
        raise _fail("campaign.base", "missing or not a string (the base scenario file)", src)
    base_path = Path(base) if Path(base).is_absolute() else Path(path).parent / base
    try:
        base_text = base_path.read_text(encoding="utf-8")
        base_cfg = config_mod.loads(base_text, source=str(base_path))
    except OSError as exc:
        raise _fail("campaign.base", f"cannot read {base_path}: {exc.strerror or exc}",
                    src) from None
    except config_mod.ConfigError as exc:
        raise _fail("campaign.base", str(exc), src) from None
    base_data = tomllib.loads(base_text)
    seed = camp.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail("campaign.seed", "must be a whole number ≥ 0", src)
    draws = camp.get("draws", 1)
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise _fail("campaign.draws", "must be a whole number ≥ 1", src)
    ctrls = camp.get("controllers", ["adaptive"])
    if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) for c in ctrls):
        raise _fail("campaign.controllers", "must be a non-empty list of names", src)
    for c in ctrls:
        if c not in CONTROLLERS:
            raise _fail("campaign.controllers", f"unknown controller {c!r} (one of "
                                                f"{', '.join(CONTROLLERS)})", src)
    dur = camp.get("duration_s")
    if dur is not None and not (_num(dur) and dur > 0):
        raise _fail("campaign.duration_s", "must be a positive number", src)
    chunk = camp.get("chunk_size", DEFAULT_CHUNK)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise _fail("campaign.chunk_size", "must be a whole number ≥ 1", src)
    div = camp.get("diverged_pos_err_m", DIVERGED_POS_ERR_M)
    if not (_num(div) and div > 0):
        raise _fail("campaign.diverged_pos_err_m", "must be a positive number", src)

    model = base_cfg.scenario.model
    unknown = model.unknown_names
    terms = [t.name for t in model.damping]
    grid = data.get("grid", {})
    rand = data.get("random", {})
    if not isinstance(grid, dict):
        raise _fail("grid", "must be a table", src)
    if not isinstance(rand, dict):
        raise _fail("random", "must be a table", src)
    grid_vals = {}
    for k, v in grid.items():
        _check_variable(k, "grid", base_data, unknown, terms, src)
        grid_vals[k] = _grid_values(k, v, src)
    laws = {}
    for k, v in rand.items():
        if k in grid_vals:
            raise _fail(f"random.{k}", "already varied in [grid]", src)
        _check_variable(k, "random", base_data, unknown, terms, src)
        laws[k] = _random_law(k, v, src)

    spec = Spec(src, str(base_path), base_text, seed, tuple(ctrls),
                None if dur is None else float(dur), chunk, float(div))
    keys = list(grid_vals)
    run_id = 0
    case = 0
    for combo in itertools.product(*(grid_vals[k] for k in keys)):
        for _ in range(draws):
            run_seed = int(np.random.SeedSequence([seed, case]).generate_state(1)[0])
            rng = np.random.default_rng(run_seed)
            values = dict(zip(keys, combo, strict=True))
            for k, (law, a, b) in laws.items():
                values[k] = float(rng.uniform(a, b) if law == "uniform" else rng.normal(a, b))
            for c in ctrls:
                spec.runs.append(Run(run_id, case, c, run_seed, values,
                                     tuple(case_overrides(values, base_data, c))))
                run_id += 1
            case += 1
    # Validate once, with the first case: a bad key or value is a spec error, not N failures.
    first = spec.runs[0]
    try:
        config_mod.loads(base_text, source=str(base_path), overrides=first.overrides)
    except config_mod.ConfigError as exc:
        raise SpecError(f"{src}: {exc}") from None
    load_spec_digest(spec)
    return spec


def rerun_command(spec: Spec, run: Run) -> str:
    """The ``vesselguide sim`` command that runs ``run`` alone."""
    args = ["vesselguide", "sim", spec.base_path]
    if spec.duration_s is not None:
        args += ["--duration", repr(spec.duration_s)]
    if CONTROLLERS[run.controller] == "scalar":
        args += ["--controller", run.controller]
    for o in run.overrides:
        args += ["--set", o]
    return shlex.join(args)


# ---- running a chunk (in a worker) -------------------------------------------------------

def flat_summary(summary: dict) -> dict:
    """sim.metrics.summarize's figures as flat columns (the table's metric columns)."""
    out = {k: summary.get(k) for k in ("duration_s", "final_pos_err_m", "final_heading_err_rad",
                                       "t_converge_s", "rms_pos_err_last_100s_m",
                                       "max_pos_err_last_100s_m", "vc_err_m_s",
                                       "saturated_fraction")}
    if summary.get("vc_hat") is not None:
        out["vc_hat_n_m_s"], out["vc_hat_e_m_s"] = summary["vc_hat"]
    tau = summary["max_abs_tau"]
    out["max_abs_tau_u_N"], out["max_abs_tau_v_N"], out["max_abs_tau_r_N_m"] = tau
    eff = summary["control_effort"]
    out["effort_u_N_s"], out["effort_v_N_s"], out["effort_r_N_m_s"] = eff
    for n, v in (summary.get("phi_hat") or {}).items():
        out[f"phi_hat_{n}"] = v
    for n, v in (summary.get("phi_rel_err_pct") or {}).items():
        out[f"phi_rel_err_pct_{n}"] = v
    return out


def _scalar_metrics(scenario, controller: str, duration_s) -> dict:
    if CONTROLLERS.get(controller) == "scalar":
        from sim.runner import controller_summary

        rows, summary = controller_summary(scenario, controller, duration_s)
        out = flat_summary(summary)
    else:
        from sim.metrics import summarize
        from sim.runner import Mode, run

        rows = run(scenario, mode=Mode.SAMPLED, duration_s=duration_s, truth_known=False).rows
        out = flat_summary(summarize(rows, scenario.model.unknown_names,
                                     current_ned=scenario.current_ned,
                                     phi_u_true=scenario.phi_u_true))
    out["max_pos_err_m"] = max(r["pos_err"] for r in rows)
    return out


def _finite_or_none(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def run_chunk(task: dict) -> list[dict]:
    """Run one chunk: ``task`` = base text and path, duration, threshold, runs (dicts).

    Pure and deterministic (no clock in the results): whichever process runs a chunk,
    it returns the same records. Never raises for a run: failures become records.
    """
    from sim.batch import Batch, structure_key, supported

    base_text, base_path = task["base_text"], task["base_path"]
    dur, div = task["duration_s"], task["diverged_pos_err_m"]
    records: dict[int, dict] = {}
    groups: dict[tuple, list] = {}
    for r in task["runs"]:
        rec = {"run_id": r["run_id"], "status": "ok", "error": None, "engine": None}
        records[r["run_id"]] = rec
        try:
            sc = config_mod.loads(base_text, source=base_path,
                                  overrides=r["overrides"]).scenario
        except (config_mod.ConfigError, ValueError) as exc:
            rec.update(status="failed", error=str(exc))
            continue
        rec["current_north_m_s"], rec["current_east_m_s"] = sc.current_ned
        if CONTROLLERS[r["controller"]] == "batch" and supported(sc) is None:
            groups.setdefault(structure_key(sc, dur), []).append((rec, sc, r))
        else:
            _run_scalar(rec, sc, r["controller"], dur, div)
    for members in groups.values():
        try:
            res = Batch([sc for _, sc, _ in members], dur).run(diverged_pos_err_m=div)
        except Exception as exc:  # noqa: BLE001  correctness first: fall back, per run
            for rec, sc, r in members:
                rec["batch_error"] = f"{type(exc).__name__}: {exc}"
                _run_scalar(rec, sc, r["controller"], dur, div)
            continue
        for i, (rec, _sc, _r) in enumerate(members):
            rec["engine"] = "batch"
            for k, v in res.metrics.items():
                if k == "diverged":
                    rec[k] = bool(v[i])
                else:
                    rec[k] = _finite_or_none(v[i])
    return [records[r["run_id"]] for r in task["runs"]]


def _run_scalar(rec, sc, controller, dur, div) -> None:
    rec["engine"] = "scalar"
    try:
        with np.errstate(all="ignore"):
            m = _scalar_metrics(sc, controller, dur)
    except (ValueError, OverflowError, ZeroDivisionError, ArithmeticError) as exc:
        # a run that blows up (e.g. math.cos of an infinite heading) has diverged
        rec.update(diverged=True, error=f"{type(exc).__name__}: {exc}")
        return
    except Exception as exc:  # noqa: BLE001  a failing run never stops the rest
        rec.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return
    rec.update({k: _finite_or_none(v) for k, v in m.items()})
    e = m["max_pos_err_m"]  # over the whole run, as the batch engine checks it
    rec["diverged"] = not (math.isfinite(m["final_pos_err_m"]) and e <= div)


# ---- execution, resume, output -----------------------------------------------------------

def chunk_tasks(spec: Spec) -> list[dict]:
    runs = spec.runs
    out = []
    for i in range(0, len(runs), spec.chunk_size):
        out.append({
            "index": i // spec.chunk_size, "base_text": spec.base_text,
            "base_path": spec.base_path, "duration_s": spec.duration_s,
            "diverged_pos_err_m": spec.diverged_pos_err_m,
            "runs": [{"run_id": r.run_id, "controller": r.controller,
                      "overrides": list(r.overrides)} for r in runs[i:i + spec.chunk_size]],
        })
    return out


class Progress:
    """tqdm when installed (runs, rate, time left on stderr), else plain lines."""

    def __init__(self, total: int, done: int, enabled: bool = True):
        self.total, self.done, self.t0, self.start = total, done, time.monotonic(), done
        self.bar = None
        self.enabled = enabled
        self._last = 0.0
        if not enabled:
            return
        try:
            from tqdm import tqdm
        except ImportError:
            return
        self.bar = tqdm(total=total, initial=done, unit="run", file=sys.stderr,
                        desc="campaign", dynamic_ncols=True, smoothing=0.1)

    def update(self, n: int) -> None:
        self.done += n
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(n)
            return
        now = time.monotonic()
        if now - self._last < 2.0 and self.done < self.total:
            return
        self._last = now
        rate = (self.done - self.start) / max(now - self.t0, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        print(f"campaign: {self.done}/{self.total} runs, {rate:.1f} runs/s, "
              f"{left:.0f} s left", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class Outcome:
    out_dir: Path
    table: Path | None
    records: list[dict]
    chunks_total: int
    chunks_done: int
    chunks_skipped: int
    wall_s: float
    errors: list[str]


def _manifest(spec: Spec) -> dict:
    return {"spec": spec.path, "base": spec.base_path, "digest": spec.digest,
            "runs": len(spec.runs), "chunk_size": spec.chunk_size,
            "controllers": list(spec.controllers), "seed": spec.seed}


def run_campaign(spec: Spec, out_dir: str | os.PathLike, *, workers: int | None = None,
                 scheduler: str | None = None, client=None, progress: bool = True,
                 executor_factory: Callable | None = None) -> Outcome:
    """Run (or resume) a campaign into ``out_dir``; see the module docstring.

    ``scheduler``: a Dask scheduler address (``tcp://host:8786``) or ``"local"`` for a
    LocalCluster; ``client``: a dask.distributed Client to use as is. Otherwise
    ``workers`` local processes (default: the CPU count).
    """
    out = Path(out_dir)
    chunks_dir = out / "chunks"
    chunks_dir.mkdir(parents=True, exist_ok=True)
    man_path = out / "campaign.json"
    manifest = _manifest(spec)
    if man_path.exists():
        try:
            old = json.loads(man_path.read_text(encoding="utf-8"))
        except ValueError:
            old = {}
        if old.get("digest") != spec.digest:
            raise SpecError(f"{out}: holds another campaign (spec digest {old.get('digest')}, "
                            f"this one {spec.digest}); use another --out")
    else:
        atomic_write(man_path, json.dumps(manifest, indent=2) + "\n")
    tasks = chunk_tasks(spec)
    todo = [t for t in tasks if not (chunks_dir / f"chunk-{t['index']:06d}.json").exists()]
    skipped = len(tasks) - len(todo)
    done_runs = sum(len(t["runs"]) for t in tasks) - sum(len(t["runs"]) for t in todo)
    bar = Progress(len(spec.runs), done_runs, progress)
    errors: list[str] = []
    t0 = time.perf_counter()

    def store(task, records):
        path = chunks_dir / f"chunk-{task['index']:06d}.json"
        atomic_write(path, json.dumps({"digest": spec.digest, "records": records}) + "\n")
        bar.update(len(records))

    try:
        if todo:
            if client is not None or scheduler:
                _run_dask(todo, store, errors, client, scheduler, workers)
            else:
                _run_local(todo, store, errors, workers, executor_factory)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    records = _collect(spec, chunks_dir, len(tasks))
    table = None
    written = sum(1 for t in tasks if (chunks_dir / f"chunk-{t['index']:06d}.json").exists())
    if written == len(tasks):
        table = write_table(records, out)
    return Outcome(out, table, records, len(tasks), written - skipped, skipped, wall, errors)


def _run_local(todo, store, errors, workers, executor_factory) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    n = workers or os.cpu_count() or 1
    if n == 1 and executor_factory is None:
        for task in todo:
            store(task, run_chunk(task))
        return
    factory = executor_factory or (lambda: ProcessPoolExecutor(max_workers=n))
    ex = factory()
    try:
        futs = {ex.submit(run_chunk, t): t for t in todo}
        for f in as_completed(futs):
            task = futs[f]
            try:
                store(task, f.result())
            except BrokenProcessPool as exc:
                errors.append(f"chunk {task['index']}: worker lost ({exc})")
            except Exception as exc:  # noqa: BLE001  record, keep the others going
                errors.append(f"chunk {task['index']}: {type(exc).__name__}: {exc}")
    except KeyboardInterrupt:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


def _run_dask(todo, store, errors, client, scheduler, workers) -> None:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SpecError("--scheduler needs dask.distributed (pip install "
                        "'vesselguide[campaign]')") from None
    own = []
    if client is None:
        if scheduler == "local":
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                   threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            own.append(cluster)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout=30)
            except (OSError, TimeoutError, ValueError) as exc:
                raise SpecError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        own.insert(0, client)
    try:
        futs = client.map(run_chunk, todo, key=[f"vesselguide-chunk-{t['index']}-"
                                                f"{hashlib.sha1(json.dumps(t['runs']).encode()).hexdigest()[:12]}"
                                                for t in todo], pure=False)
        by_key = {f.key: t for f, t in zip(futs, todo, strict=True)}
        for f in as_completed(futs):
            task = by_key[f.key]
            try:
                store(task, f.result())
            except Exception as exc:  # noqa: BLE001
                errors.append(f"chunk {task['index']}: {type(exc).__name__}: {exc}")
    finally:
        for o in own:
            o.close()


def _collect(spec: Spec, chunks_dir: Path, n_chunks: int) -> list[dict]:
    """Every run's row: its plan (draws, seed, command) and, where done, its record."""
    done: dict[int, dict] = {}
    for i in range(n_chunks):
        path = chunks_dir / f"chunk-{i:06d}.json"
        if path.exists():
            for rec in json.loads(path.read_text(encoding="utf-8"))["records"]:
                done[rec["run_id"]] = rec
    rows = []
    for r in spec.runs:
        row = {"run_id": r.run_id, "case": r.case, "controller": r.controller, "seed": r.seed}
        for k, v in r.draws.items():
            row[f"draw.{k}"] = json.dumps(v) if isinstance(v, list) else float(v)
        rec = done.get(r.run_id)
        if rec is None:
            row["status"] = "pending"
        else:
            row.update(rec)
        cn, ce = row.get("current_north_m_s"), row.get("current_east_m_s")
        if cn is not None:
            row["current_speed_m_s"] = math.hypot(cn, ce)
            row["current_direction_deg"] = math.degrees(math.atan2(ce, cn)) % 360.0
        t = row.get("t_converge_s")
        row["converged"] = (row.get("status") == "ok" and not row.get("diverged")
                            and t is not None)
        row["command"] = rerun_command(spec, r)
        rows.append(row)
    return rows


def _columns(records: list[dict]) -> list[str]:
    cols: list[str] = []
    seen = set()
    for rec in records:
        for k in rec:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    return cols


def write_table(records: list[dict], out: Path) -> Path:
    """runs.parquet (pyarrow) or runs.csv (without it), atomically; returns its path."""
    cols = _columns(records)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pa = None
    if pa is not None:
        table = pa.Table.from_pylist([{c: rec.get(c) for c in cols} for rec in records])
        path = out / "runs.parquet"
        atomic_write(path, lambda fh: pq.write_table(table, fh), binary=True)
        return path
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for rec in records:
        w.writerow(["" if rec.get(c) is None else
                    (repr(rec[c]) if isinstance(rec[c], float) else rec[c]) for c in cols])
    path = out / "runs.csv"
    atomic_write(path, buf.getvalue())
    return path


def read_table(path: str | os.PathLike) -> list[dict]:
    """The rows of runs.parquet or runs.csv (numbers as floats, empty as None)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq
        return pq.read_table(path).to_pylist()
    import csv

    out = []
    with open(path, encoding="utf-8", newline="") as fh:
        for row in csv.DictReader(fh):
            rec = {}
            for k, v in row.items():
                if v == "":
                    rec[k] = None
                elif v in ("True", "False"):
                    rec[k] = v == "True"
                else:
                    try:
                        rec[k] = float(v) if k not in ("run_id", "case", "seed") else int(v)
                    except ValueError:
                        rec[k] = v
            out.append(rec)
    return out


# ---- the command line (bridge.cli.main delegates here) --------------------------------------

def add_parser(sub, positive_int):
    """``vesselguide campaign`` on the CLI's subparsers; returns its parser."""
    c = sub.add_parser(
        "campaign", help="robustness campaign: many runs of a scenario's variations",
        description="Run every variation of a base scenario that SPEC names (grids and "
                    "seeded random draws of current, initial state, estimates, true "
                    "coefficients, gains; controllers adaptive/oracle/fixed, pid, los), in "
                    "chunks over local processes or a Dask cluster, resumable; writes "
                    "DIR/runs.parquet (runs.csv without pyarrow) and DIR/report.md with "
                    "figures (matplotlib).",
    )
    c.add_argument("spec", metavar="SPEC.toml", help="campaign spec, e.g. "
                                                     "configs/campaign-currents.toml")
    c.add_argument("--out", default="campaign", metavar="DIR",
                   help="output directory (default: campaign); run again to resume")
    c.add_argument("--workers", type=positive_int, metavar="N",
                   help="local worker processes (default: the CPU count)")
    c.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask cluster: scheduler address (tcp://host:8786), or "
                        "'local' for a LocalCluster of --workers processes")
    c.add_argument("--chunk-size", type=positive_int, metavar="K",
                   help="runs per chunk (default: campaign.chunk_size or 200)")
    c.add_argument("--no-report", action="store_true", help="only the table, no report")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    return c


def command(args) -> int:
    """Run the ``campaign`` subcommand; SpecError becomes exit 2 in bridge.cli.main."""
    spec = load_spec(args.spec)
    if args.chunk_size:
        spec.chunk_size = args.chunk_size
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


def load_spec_digest(spec: Spec) -> None:
    """Recompute the digest after a change of chunking (chunks of another size differ)."""
    h = hashlib.sha256()
    h.update(spec.base_text.encode())
    h.update(json.dumps([spec.duration_s, spec.chunk_size, spec.diverged_pos_err_m,
                         [(r.controller, r.overrides) for r in spec.runs]]).encode())
    spec.digest = h.hexdigest()[:16]
