"""Every key a scenario reader accepts is declared beside it (unit, meaning), and
`vesselguide config show` / `config check` print what the readers read."""

import ast
from pathlib import Path

import pytest
from cli_helpers import ROOT, main_in_process

import bridge.core.settings  # noqa: F401  (the readers' modules declare their keys)
import bridge.gcs.frontend  # noqa: F401
import bridge.sitl.firmware  # noqa: F401
import sim.estimation  # noqa: F401
import sim.plant_config  # noqa: F401
import sim.thrusters  # noqa: F401
from bridge.cli.config_cmds import read_all, show_lines
from sim import config as config_mod

#: the modules holding a section reader (sim.config's docstring names them)
READERS = ("sim/config.py", "sim/plant_config.py", "sim/estimation.py", "sim/thrusters.py",
           "sim/wire/calibration.py", "sim/wire/mission.py", "bridge/core/settings.py",
           "bridge/gcs/frontend.py", "bridge/sitl/firmware.py")
METHODS = {"get", "number", "numbers", "integer", "string", "boolean", "table"}

#: scenarios reaching every branch of the readers: each shipped one, and variants
VARIANTS = [(str(p.relative_to(ROOT)), ()) for p in sorted((ROOT / "configs").glob("*.toml"))
            if not p.name.startswith("campaign-")] + [
    ("configs/paper.toml", ('path={type="line", course_deg=30.0}',
                            'current={type="tidal", north_m_s=1.0, east_m_s=0.0, '
                            'rotation_period_s=600.0}', "plant.telemetry_outage_start_s=5.0",
                            'autopilot={model="vectored", parameters={SIM_RATE_HZ=400}}')),
    ("configs/paper.toml", ("controller.phi_hat_bounds={\"X_|u|u\" = [-10.0, 0.0]}",)),
]


def _literal_keys(path: Path) -> set[str]:
    """The string literals a reader passes as the key to a section's reading methods
    (``sec.number("x_m", …)``), not a dict's own ``.get`` (``sec.data.get``)."""
    keys = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr in METHODS and node.args
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
                and not (isinstance(node.func.value, ast.Attribute)
                         and node.func.value.attr == "data")):
            if node.func.attr == "get" and not _is_section(node.func.value):
                continue
            keys.add(node.args[0].value)
    return keys


def _is_section(node) -> bool:
    """``sec``, ``csec``, ``t``, … : a name the readers use for a section view."""
    return isinstance(node, ast.Name) and (node.id.endswith("sec") or node.id in {"t", "est",
                                                                                  "init", "sim"})


def test_every_key_a_reader_reads_literally_is_declared():
    declared = {k for table in config_mod.KEYS.values() for k in table}
    missing = {p: sorted(_literal_keys(ROOT / p) - declared) for p in READERS}
    assert not any(missing.values()), f"keys read without a describe(...) entry: {missing}"
    assert "lambda" in _literal_keys(ROOT / "sim/config.py")  # the scan sees the readers


@pytest.mark.parametrize("path,sets", VARIANTS, ids=lambda v: str(v)[:40])
def test_every_key_read_from_a_scenario_has_a_unit_and_a_meaning(path, sets):
    cfg = config_mod.load(ROOT / path, overrides=sets, record=True)
    read_all(cfg)
    assert cfg.readings, "nothing recorded"
    assert config_mod.undescribed(cfg.readings) == []
    for r in cfg.readings:
        d = config_mod.description(r.key)
        assert d is None or (len(d) in (2, 3) and d[1]), r.key


def test_a_key_read_without_a_declaration_is_found():
    readings = []
    sec = config_mod._Section("x.toml", {"new_key_s": 1.0}, "bridge", readings=readings)
    sec.number("new_key_s", 0.0)
    sec.number("keepalive_s", 0.25)
    assert config_mod.undescribed(readings) == ["bridge.new_key_s"]


def test_typos_and_set_errors_name_the_typo_and_the_set():
    text = (ROOT / "configs/paper.toml").read_text()
    with pytest.raises(config_mod.ConfigError,
                       match=r"controller\.lambda: missing key; controller\.lamda is given"):
        config_mod.loads(text.replace("\nlambda", "\nlamda"), "x.toml")
    with pytest.raises(config_mod.ConfigError,
                       match=r"^--set controller\.K2 \(over x\.toml\): controller\.K2: must"):
        config_mod.loads(text, "x.toml", overrides=["controller.K2=150"])
    # a key this config does not read (constant current) is still known from the declarations
    with pytest.raises(config_mod.ConfigError, match="did you mean current.rotation_period_s"):
        config_mod.loads(text, "x.toml", overrides=["current.rotation_period=600"])


def test_a_campaign_spec_given_as_a_scenario_is_named_as_such():
    with pytest.raises(config_mod.ConfigError, match=r"a campaign spec \(it has \[campaign\]\)"
                                                     r", not a scenario file"):
        config_mod.load(ROOT / "configs/campaign-currents.toml")


def test_config_show_prints_every_key_read_with_its_default_and_meaning(capsys, monkeypatch):
    p = main_in_process(["config", "show", "configs/paper.toml", "--set",
                         "bridge.keepalive_s=0.5"], capsys, monkeypatch, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    cfg = config_mod.load(ROOT / "configs/paper.toml", record=True)
    read_all(cfg)
    for r in cfg.readings:
        if not r.table:
            assert f"\n{r.key.rpartition('.')[2].join(('', ' = '))}" in out or \
                f'"{r.key.rpartition(".")[2]}" = ' in out, r.key
    line = next(x for x in out.splitlines() if x.startswith("keepalive_s = "))
    assert line.startswith("keepalive_s = 0.5 ") and "[s] default 0.25; from --set" in line
    assert "re-sent" in line
    assert "gamma_dot_max_m_s = 2.1 " in out  # no float noise
    assert show_lines(cfg)[0].startswith("# ")


def test_config_check_is_one_line_either_way(tmp_path, capsys, monkeypatch):
    p = main_in_process(["config", "check", "configs/circle.toml"], capsys, monkeypatch,
                        cwd=ROOT)
    assert p.returncode == 0 and "a valid scenario" in p.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "configs/paper.toml").read_text().replace("keepalive", "x"))
    bad.write_text((ROOT / "configs/paper.toml").read_text() + "\n[bridge]\nkeepalive = 1\n")
    p = main_in_process(["config", "check", bad], capsys, monkeypatch, cwd=ROOT)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert "bridge.keepalive: unknown key; did you mean bridge.keepalive_s?" in p.stderr


def test_docs_configuration_names_every_declared_key():
    doc = (ROOT / "docs/configuration.md").read_text()
    missing = []
    for sec, table in config_mod.KEYS.items():
        for k in table:
            generic = k
            for axis in ("surge", "sway", "yaw"):
                generic = generic.replace(f"_{axis}", "_A") if sec == "bridge.calibration" \
                    else generic
            forms = (f"`{k}`", f"`{generic}`", f"`[{k}]`", f".{k}`", f"[{sec}.{k}]")
            if k != "*" and not any(f in doc for f in forms):
                missing.append(f"{sec}.{k}" if sec else k)
    assert not missing, f"docs/configuration.md does not name {missing}"
