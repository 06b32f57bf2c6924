"""What varies in a campaign: grid values, random laws, each case as ``--set`` overrides.

:func:`grid_values` and :func:`random_law` check and expand the ``[grid]`` and
``[random]`` entries, :func:`check_variable` that a key names a campaign variable or a key
of the base file, :func:`case_overrides` turns one case's values into the overrides of
one controller's run, and :func:`plan_runs` draws every case (seeded per case) and plans
one :class:`~bridge.analysis.campaign.spec.Run` per case and controller.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence

import numpy as np

from controller.registry import entry

from .spec import Run, Spec, _fail, _num


def grid_values(key: str, v, src: str) -> list:
    """The values of ``[grid] key``: a list, or {start, stop, num, endpoint} (numpy.linspace)."""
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


def random_law(key: str, v, src: str) -> tuple[str, float, float]:
    """``[random] key`` as (\"uniform\" or \"normal\", a, b)."""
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


def check_variable(key: str, where: str, base_data: dict, unknown: Sequence[str],
                    terms: Sequence[str], src: str) -> None:
    """SpecError unless ``key`` (in section ``where``) is a campaign variable or a key of
    the base file."""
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
    """A TOML value for ``v``, to 12 significant digits: no float noise in the commands
    (0.7 x 339.0 is 237.3, not 237.29999999999998). The run reads this text back, so it
    is exactly what the run used and its command reproduces it."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(f"{float(v):.12g}"))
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
    """The ``--set`` overrides of one case (variable values) for one controller.

    A controller that is a variant of the adaptive law (controller.registry.AdaptiveVariant)
    is expressed here, so that each run is exactly ``vesselguide sim BASE --set …``: its
    estimates start at the truth (``from_truth``), its Σ and Γ are zero (not ``adapt``).
    """
    variant = entry(controller).variant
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
    if variant is not None and variant.from_truth:
        err = 0.0
    else:
        err = values.get("estimate_error_pct")
    if err is not None:
        f = 1.0 - err / 100.0
        out += [f"initial.estimates.vc_hat_north_m_s={_fmt(f * vc[0])}",
                f"initial.estimates.vc_hat_east_m_s={_fmt(f * vc[1])}"]
        out += [f"initial.estimates.phi_hat.{_key(t['name'])}="
                f"{_fmt(f * float(t['coefficient']))}" for t in unknown]
    if variant is not None and not variant.adapt:
        out.append("controller.Sigma1=[0.0, 0.0]")
        out += [f"controller.Gamma.{_key(t['name'])}=0.0" for t in unknown]
    return out


def plan_runs(spec: Spec, base_data: dict, grid_vals: dict, laws: dict, draws: int) -> None:
    """Append to ``spec.runs`` every case of the grid's cartesian product, ``draws`` times
    with the random laws drawn (a seed per case: ``SeedSequence([spec.seed, case])``), each
    with every controller of the spec (paired comparison)."""
    keys = list(grid_vals)
    run_id = 0
    case = 0
    for combo in itertools.product(*(grid_vals[k] for k in keys)):
        for _ in range(draws):
            run_seed = int(np.random.SeedSequence([spec.seed, case]).generate_state(1)[0])
            rng = np.random.default_rng(run_seed)
            values = dict(zip(keys, combo, strict=True))
            for k, (law, a, b) in laws.items():
                values[k] = float(rng.uniform(a, b) if law == "uniform" else rng.normal(a, b))
            for c in spec.controllers:
                spec.runs.append(Run(run_id, case, c, run_seed, values,
                                     tuple(case_overrides(values, base_data, c))))
                run_id += 1
            case += 1
