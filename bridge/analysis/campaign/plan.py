"""Reading a campaign spec: :func:`load_spec` checks every key and plans the runs."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

from controller.registry import refusal
from sim import config as config_mod

from .draws import check_variable, grid_values, plan_runs, random_law
from .spec import (
    CONTROLLERS,
    DEFAULT_CHUNK,
    DIVERGED_POS_ERR_M,
    Spec,
    SpecError,
    _fail,
    _num,
    load_spec_digest,
)


def load_spec(path: str | os.PathLike) -> Spec:
    """Read a campaign spec and plan its runs.

    Parameters
    ----------
    path:
        The spec (TOML; see :mod:`bridge.analysis.campaign`).

    Returns
    -------
    The :class:`~bridge.analysis.campaign.spec.Spec` with its runs and digest. Raises
    SpecError (one line naming the key) on any problem.
    """
    src = str(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise SpecError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"{src}: not valid TOML: {exc}") from None
    extra = sorted(set(data) - {"campaign", "grid", "random"})
    if "campaign" not in data and "vessel" in data:
        raise SpecError(f"{src}: a scenario file (it has [vessel]), not a campaign spec (which "
                        "has [campaign] base = SCENARIO and [grid] or [random], as "
                        "configs/campaign-small.toml): give a scenario to sim, sitl or "
                        "bridge, or name it as a spec's base")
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
        why = refusal(c, base_cfg.scenario.model)  # [vessel] actuated of the base
        if why:
            raise _fail("campaign.controllers", why, src)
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
        check_variable(k, "grid", base_data, unknown, terms, src)
        grid_vals[k] = grid_values(k, v, src)
    laws = {}
    for k, v in rand.items():
        if k in grid_vals:
            raise _fail(f"random.{k}", "already varied in [grid]", src)
        check_variable(k, "random", base_data, unknown, terms, src)
        laws[k] = random_law(k, v, src)

    spec = Spec(src, str(base_path), base_text, seed, tuple(ctrls),
                None if dur is None else float(dur), chunk, float(div))
    plan_runs(spec, base_data, grid_vals, laws, draws)
    # Validate once, with the first case: a bad key or value is a spec error, not N failures.
    first = spec.runs[0]
    try:
        config_mod.loads(base_text, source=str(base_path), overrides=first.overrides)
    except config_mod.ConfigError as exc:
        raise SpecError(f"{src}: {exc}") from None
    load_spec_digest(spec)
    return spec
