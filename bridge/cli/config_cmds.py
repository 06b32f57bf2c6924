"""The ``config`` command: ``config show CONFIG`` (every key the readers read, with its value,
default, unit and one line of meaning) and ``config check CONFIG`` (valid or one line).

Nothing here lists keys: the scenario is loaded with ``record=True`` and every section's
reader is run on it (:func:`read_all`), so what is printed is what the readers read, and
the units and meanings are their declarations (:data:`sim.config.KEYS`, beside each
reader). A key another reader adds appears here by itself; a reader key without a
declaration fails ``tests/test_config_keys.py``.
"""

from __future__ import annotations

import json
import math

from bridge.cli.options import set_option
from bridge.cli.runs import UsageError
from sim import config as config_mod


def add_parser(sub) -> None:
    """Add ``config`` (with ``show`` and ``check``) to the CLI's subparsers."""
    c = sub.add_parser(
        "config", help="show every key of a scenario with its value, default, unit and "
                       "meaning, or check it",
        description="show: every key the readers read from CONFIG (with --set on top): "
                    "value, default, unit, one line of meaning, and the keys of each "
                    "section this config does not use. check: read CONFIG as every "
                    "command would, print one line (exit 0) or the problem (exit 2).")
    csub = c.add_subparsers(dest="config_command", metavar="show|check", required=True)
    for name, func, what in (("show", _cmd_show, "print every key"),
                             ("check", _cmd_check, "check the file, one line")):
        p = csub.add_parser(name, help=what, description=c.description)
        p.add_argument("config", help="scenario file (TOML), e.g. configs/paper.toml")
        set_option(p)
        if name == "show":
            p.add_argument("--section", metavar="NAME",
                           help="only this section and the tables in it (e.g. bridge, "
                                "bridge.calibration)")
        p.set_defaults(func=func)


def read_all(cfg) -> None:
    """Run every section's reader on ``cfg`` (raises ConfigError): [bridge] with
    [observer] and [bridge.calibration], [plant], [gcs], [autopilot], [thrusters]."""
    from bridge.core.settings import bridge_settings
    from bridge.gcs.frontend import gcs_settings
    from bridge.sitl.firmware import AutopilotSection
    from sim.plant_config import plant_settings
    from sim.thrusters import from_config

    bridge_settings(cfg)
    plant_settings(cfg)
    gcs_settings(cfg)
    AutopilotSection.read(cfg)
    from_config(cfg)


def load_all(path: str, sets=()) -> config_mod.Config:
    """The config read by every reader, with its readings; UsageError (exit 2) if bad."""
    try:
        cfg = config_mod.load(path, overrides=sets, record=True)
        read_all(cfg)
    except config_mod.ConfigError as exc:
        raise UsageError(str(exc)) from None
    return cfg


def toml_value(v) -> str:
    """A value as TOML (inline), for printing."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):  # 15 digits: no float noise (2.0999999999999996 is 2.1)
        if math.isinf(v) or math.isnan(v):
            return "nan" if math.isnan(v) else "inf" if v > 0 else "-inf"
        text = f"{v:.15g}"
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    return "none" if v is None else str(v)


def _key(k: str) -> str:
    return k if k.replace("_", "").isalnum() else json.dumps(k)


def _unique(readings):
    seen: dict[str, config_mod.Reading] = {}
    for r in readings:
        seen.setdefault(r.key, r)
    return list(seen.values())


def show_lines(cfg, section: str | None = None) -> list[str]:
    """The lines of ``config show``: per section, each key read as ``key = value`` with a
    comment (unit; default or required; --set; meaning), then the section's keys this
    config leaves unread."""
    readings = _unique(cfg.readings or [])
    sections: dict[str, list] = {}
    for r in readings:
        prefix, _, _ = r.key.rpartition(".")
        if r.table:
            sections.setdefault(r.key, [])
        else:
            sections.setdefault(prefix, []).append(r)
    lines = [f"# {cfg.source}: every key the readers read"
             + (f", with --set {' '.join(sorted(cfg.set_keys))}" if cfg.set_keys else ""),
             "# key = value   # [unit] default (or required); meaning"]
    if section is not None:
        chosen = {p: v for p, v in sections.items()
                  if p == section or p.startswith(section + ".")
                  or config_mod.section_name(p) == section}
        if not chosen:
            raise UsageError(f"config show --section {section}: no such section read from "
                             f"{cfg.source} (sections: {', '.join(k for k in sections if k)})")
        sections = chosen
    for prefix, items in sections.items():
        name = config_mod.section_name(prefix)
        if not items and "*" in config_mod.KEYS.get(name, {}):  # e.g. no uncertain terms
            continue
        head = (f"[[{name[:-2]}]]" if name.endswith("[]") else f"[{prefix}]") if prefix else ""
        meaning = (config_mod.KEYS.get("", {}).get(prefix.split(".")[0], ("", ""))[1]
                   if prefix and "." not in prefix else "")
        lines += ["", head + (f"    # {meaning}" if meaning else "")] if head else [""]
        read_here = set()
        for r in items:
            k = r.key.rpartition(".")[2]
            read_here.add(k)
            d = config_mod.description(r.key) or ("?", "(no description)")
            unit = f"[{d[0]}] " if d[0] else ""
            if r.default == config_mod.REQUIRED:
                dflt = d[2] if len(d) > 2 else "required"
            else:
                dflt = "default " + toml_value(r.default)
            origin = "; from --set" if r.origin == "--set" else ""
            if isinstance(r.value, list) and r.value and all(isinstance(x, dict)
                                                             for x in r.value):
                lines.append(f"# {k}: {len(r.value)} tables [[{r.key}]], below; {d[1]}")
                continue
            text = f"{_key(k)} = {toml_value(r.value)}"
            lines.append(f"{text:<34} # {unit}{dflt}{origin}; {d[1]}")
        declared = config_mod.KEYS.get(name, {})
        others = [k for k in declared if k != "*" and k not in read_here
                  and f"{prefix}.{k}" not in sections]
        if others and not name.endswith("[]"):
            lines.append(f"# not used by this config: {', '.join(others)}")
    return lines


def _cmd_show(args) -> int:
    cfg = load_all(args.config, args.set)
    print("\n".join(show_lines(cfg, args.section)))
    return 0


def _cmd_check(args) -> int:
    cfg = load_all(args.config, args.set)
    readings = [r for r in _unique(cfg.readings or []) if not r.table]
    given = sum(r.origin != "default" for r in readings)
    sc = cfg.scenario
    print(f"{args.config}: a valid scenario: {len(readings)} keys read ({given} given, "
          f"{len(readings) - given} defaults); controller {sc.controller_type}, "
          f"{sc.duration_s:g} s at {sc.control_rate_hz:g} Hz"
          + "".join(f"; note: {n}" for n in cfg.notes))
    return 0
