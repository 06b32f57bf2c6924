"""Every command's bad arguments: one clear line on stderr and exit status 2, no traceback."""

import pytest
from cli_helpers import ROOT, run_cli

PAPER = str(ROOT / "configs" / "paper.toml")

CASES = {
    # unknown encoder
    "bridge_encoder": (["bridge", PAPER, "--connect", "udpout:127.0.0.1:9", "--encoder",
                        "bogus"], "invalid choice: 'bogus'"),
    "sitl_encoder": (["sitl", PAPER, "--encoder", "bogus"], "invalid choice: 'bogus'"),
    "replay_encoder": (["replay", "x.tlog", "--config", PAPER, "--encoder", "bogus"],
                       "invalid choice: 'bogus'"),
    # unparsable or unusable connection strings
    "bridge_link": (["bridge", PAPER, "--connect", "nonsense:::"], "cannot open link"),
    "bridge_tcp_refused": (["bridge", PAPER, "--connect", "tcp:127.0.0.1:1"],
                           "cannot open link"),
    "plant_link": (["plant", PAPER, "--listen", "udpin:host:notaport"], "cannot open link"),
    "bridge_no_link": (["bridge", PAPER], "required: --connect"),
    # missing files
    "sim_config": (["sim", "missing.toml"], "missing.toml: cannot read"),
    "bridge_config": (["bridge", "missing.toml", "--connect", "udpout:127.0.0.1:9"],
                      "missing.toml: cannot read"),
    "plant_config": (["plant", "missing.toml", "--listen", "udpin:127.0.0.1:0"],
                     "missing.toml: cannot read"),
    "sitl_config": (["sitl", "missing.toml"], "missing.toml: cannot read"),
    "replay_log": (["replay", "missing.tlog", "--config", PAPER], "no such log file"),
    "replay_config": (["replay", "missing.tlog", "--config", "missing.toml"],
                      "missing.toml: cannot read"),
    "report_input": (["report", "missing.csv", "--out", "rep"], "cannot read a run CSV"),
    "report_tlog_without_config": (["report", "x.tlog", "--out", "rep"], "needs --config"),
    # bad overrides and values
    "set_not_key_value": (["sim", PAPER, "--set", "nokey"], "expected KEY=VALUE"),
    "set_bad_value": (["sim", PAPER, "--set", "controller.K2=oops"],
                      "controller.K2: must be a list of 3 numbers"),
    "set_unknown_key": (["sim", PAPER, "--set", "controller.K7=1"], "controller.K7: unknown key"),
    "negative_speedup": (["sitl", PAPER, "--speedup", "-2"], "must be a positive number"),
    "no_command": ([], "required: COMMAND"),
    "unknown_command": (["fly"], "invalid choice: 'fly'"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_arguments_give_one_line_and_status_2(tmp_path, case):
    args, expected = CASES[case]
    p = run_cli(*args, cwd=tmp_path, timeout=30)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert expected in lines[0]
    assert "Traceback" not in p.stderr


def test_an_unusable_checkpoint_is_reported_and_the_bridge_starts_fresh(tmp_path):
    ck = tmp_path / "ck.json"
    ck.write_text('{"version": 1, "unknown_names": ["X_u"], "gamma": 0, "gamma_dot": 0,'
                  ' "vc_hat": [0, 0], "phi_hat": [0]}')
    p = run_cli("bridge", PAPER, "--connect", "udpout:127.0.0.1:9", "--checkpoint", ck,
                "--duration", "0.5", cwd=tmp_path, timeout=30)
    assert p.returncode == 0
    assert "the config estimates" in p.stderr and "starting fresh" in p.stderr
    assert "Traceback" not in p.stderr


def test_a_summary_that_is_not_an_object_is_a_usage_error(tmp_path):
    bad = tmp_path / "s.json"
    bad.write_text("[1, 2]")
    p = run_cli("report", bad, "--out", tmp_path / "rep", "--summary", bad, cwd=tmp_path)
    assert p.returncode == 2 and "not a summary" in p.stderr and "Traceback" not in p.stderr
