"""Every command's bad arguments: one clear line on stderr and exit status 2, no traceback."""

import pytest
from cli_helpers import ROOT, explain, main_in_process, run_cli

PAPER = str(ROOT / "configs" / "paper.toml")

CASES = {
    # unknown encoder
    "bridge_encoder": (["bridge", PAPER, "--connect", "udpout:127.0.0.1:9", "--encoder",
                        "bogus"], "invalid choice: 'bogus'"),
    "sitl_encoder": (["sitl", PAPER, "--encoder", "bogus"], "invalid choice: 'bogus'"),
    "replay_encoder": (["replay", "x.tlog", PAPER, "--encoder", "bogus"],
                       "invalid choice: 'bogus'"),
    # unparsable or unusable connection strings
    "bridge_link": (["bridge", PAPER, "--connect", "nonsense:::"],
                    "not a connection URL; accepted: udpin:HOST:PORT, udpout:HOST:PORT"),
    "bridge_port_range": (["bridge", PAPER, "--connect", "udpout:127.0.0.1:99999"],
                          "port 99999 is outside 1..65535; accepted: udpin:HOST:PORT"),
    "bridge_port_zero_out": (["bridge", PAPER, "--connect", "udpout:127.0.0.1:0"],
                             "port 0 is outside 1..65535"),
    "bridge_port_not_number": (["bridge", PAPER, "--connect", "foo:bar"],
                               "'foo:bar': cannot open link: not a connection URL"),
    "bridge_no_port": (["bridge", PAPER, "--connect", "udpout:127.0.0.1"],
                       "udpout needs HOST:PORT"),
    "bridge_bad_baud": (["bridge", PAPER, "--connect", "/dev/ttyUSB0,fast"],
                        "baud rate 'fast' is not a positive whole number"),
    "bridge_tcp_refused": (["bridge", PAPER, "--connect", "tcp:127.0.0.1:1"],
                           "cannot open link"),
    "plant_link": (["plant", PAPER, "--listen", "udpin:host:notaport"],
                   "--listen 'udpin:host:notaport': cannot open link: port 'notaport' is not a "
                   "number"),
    "sitl_speedup_lockstep": (["sitl", PAPER, "--speedup", "10"],
                              "--speedup 10 needs --time realtime"),
    "plant_speedup_lockstep": (["plant", PAPER, "--listen", "udpin:127.0.0.1:0", "--speedup",
                                "3"], "--speedup 3 needs --time realtime"),
    "report_not_csv": (["report", str(ROOT / "README.md"), "--out-dir", "rep"],
                       "README.md: not a run CSV of sim, sitl or replay"),
    "set_typo_top": (["sim", PAPER, "--set", "controler.K2=[1,1,1]"],
                     "--set controler.K2: controler: unknown key; did you mean controller?"),
    "set_typo_nested": (["sim", PAPER, "--set", "controller.beat=0.1"],
                        "--set controller.beat: controller.beat: unknown key; did you mean "
                        "controller.beta?"),
    "set_typo_bridge": (["bridge", PAPER, "--connect", "udpout:127.0.0.1:9", "--set",
                         "bridge.encodr=x"], "--set bridge.encodr: bridge.encodr: unknown key; "
                                             "did you mean bridge.encoder?"),
    "bridge_no_link": (["bridge", PAPER], "required: --connect"),
    # missing files
    "sim_config": (["sim", "missing.toml"], "missing.toml: cannot read"),
    "bridge_config": (["bridge", "missing.toml", "--connect", "udpout:127.0.0.1:9"],
                      "missing.toml: cannot read"),
    "plant_config": (["plant", "missing.toml", "--listen", "udpin:127.0.0.1:0"],
                     "missing.toml: cannot read"),
    "sitl_config": (["sitl", "missing.toml"], "missing.toml: cannot read"),
    "replay_log": (["replay", "missing.tlog", PAPER], "no such log file"),
    "replay_config": (["replay", "missing.tlog", "missing.toml"],
                      "missing.toml: cannot read"),
    "report_input": (["report", "missing.csv", "--out-dir", "rep"], "cannot read a run CSV"),
    "report_tlog_without_config": (["report", "x.tlog", "--out-dir", "rep"], "needs its CONFIG"),
    # bad overrides and values
    "set_not_key_value": (["sim", PAPER, "--set", "nokey"], "expected KEY=VALUE"),
    "set_bad_value": (["sim", PAPER, "--set", "controller.K2=oops"],
                      "controller.K2: must be a list of 3 numbers"),
    "set_unknown_key": (["sim", PAPER, "--set", "controller.K7=1"], "controller.K7: unknown key"),
    "negative_speedup": (["sitl", PAPER, "--speedup", "-2"], "must be a positive number"),
    "no_command": ([], "required: COMMAND"),
    "unknown_command": (["fly"], "invalid choice: 'fly'"),
}


#: Run as a user would, in a subprocess of the installed command; the other cases call
#: bridge.cli.main.main in this process (the same code, without 0.5 s of start-up each).
SUBPROCESS = {"bridge_link", "bridge_port_range", "plant_link", "sim_config", "no_command",
              "set_typo_top", "report_not_csv", "sitl_speedup_lockstep", "replay_log"}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_arguments_give_one_line_and_status_2(tmp_path, case, capsys, monkeypatch):
    args, expected = CASES[case]
    if case in SUBPROCESS:
        p = run_cli(*args, cwd=tmp_path, timeout=30)
    else:
        p = main_in_process(args, capsys, monkeypatch, cwd=tmp_path)
    assert p.returncode == 2, explain(p)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, explain(p)
    assert expected in lines[0], lines[0]
    assert "Traceback" not in p.stderr


@pytest.mark.slow
def test_an_unusable_checkpoint_is_reported_and_the_bridge_starts_fresh(tmp_path):
    ck = tmp_path / "ck.json"
    ck.write_text('{"version": 1, "unknown_names": ["X_u"], "gamma": 0, "gamma_dot": 0,'
                  ' "vc_hat": [0, 0], "phi_hat": [0]}')
    p = run_cli("bridge", PAPER, "--connect", "udpout:127.0.0.1:9", "--checkpoint", ck,
                "--duration", "0.5", cwd=tmp_path, timeout=30)
    assert p.returncode == 0, explain(p)
    assert "the config estimates" in p.stderr and "starting fresh" in p.stderr
    assert "Traceback" not in p.stderr


def test_a_summary_that_is_not_an_object_is_a_usage_error(tmp_path):
    bad = tmp_path / "s.json"
    bad.write_text("[1, 2]")
    p = run_cli("report", bad, "--out-dir", tmp_path / "rep", "--summary", bad, cwd=tmp_path)
    assert p.returncode == 2 and "not a summary" in p.stderr and "Traceback" not in p.stderr


def test_a_typo_in_the_file_suggests_the_closest_key(tmp_path):
    text = (ROOT / "configs" / "paper.toml").read_text()
    text = text.replace("lambda = 0.05", "lambda = 0.05\nbetta = 1", 1)
    cfg = tmp_path / "typo.toml"
    cfg.write_text(text)
    p = run_cli("sim", cfg, "--duration", "1", cwd=tmp_path, timeout=30)
    assert p.returncode == 2, explain(p)
    line = p.stderr.strip()
    assert line == f"vesselguide: {cfg}: controller.betta: unknown key; did you mean " \
                   "controller.beta?"


def test_listening_urls_may_ask_for_any_free_port_and_serial_needs_pyserial(monkeypatch):
    import importlib.util

    from sim.wire import urls

    assert urls.parse("udpin:127.0.0.1:0").port == 0
    assert urls.parse("tcp:localhost:5760").device == "tcp:localhost:5760"
    for bad in ("udpout:127.0.0.1:0", "tcp:h:65536", "udp::14550", "bogus"):
        with pytest.raises(urls.UrlError, match="accepted: udpin:HOST:PORT"):
            urls.parse(bad)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "serial" else real(name, *a))
    with pytest.raises(urls.UrlError, match=r"needs pyserial.*pip install pyserial"):
        urls.parse("/dev/ttyUSB0,57600")
    monkeypatch.setattr(importlib.util, "find_spec", real)
    if real("serial") is not None:
        u = urls.parse("/dev/ttyUSB0,57600")
        assert (u.kind, u.device, u.baud) == ("serial", "/dev/ttyUSB0", 57600)
        assert urls.parse("/dev/ttyACM0").baud == urls.DEFAULT_BAUD


def test_help_texts_say_which_duration_is_which_and_the_time_default(capsys, monkeypatch):
    def help_of(cmd):
        p = main_in_process([cmd, "--help"], capsys, monkeypatch)
        assert p.returncode == 0, p.stderr
        return " ".join(p.stdout.split())  # argparse wraps lines

    sitl = help_of("sitl")
    assert "lockstep (default)" in sitl and "SIMULATED seconds" in sitl
    assert "with --time realtime only" in sitl
    bridge = help_of("bridge")
    assert "WALL-CLOCK" in bridge and "pyserial" in bridge
    for cmd in ("sim", "plant"):
        assert "SIMULATED seconds" in help_of(cmd)


def test_every_subcommand_has_a_handler_in_the_help_s_order():
    from bridge.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert list(sub.choices) == ["sim", "bridge", "plant", "sitl", "replay", "report", "bench",
                                 "campaign", "calibrate", "config"]
    for name, parser in sub.choices.items():
        if name == "config":  # config show, config check
            inner = next(a for a in parser._actions if a.dest == "config_command")
            assert list(inner.choices) == ["show", "check"]
            parsers = list(inner.choices.values())
        else:
            parsers = [parser]
        for p in parsers:
            func = p.get_default("func")
            assert callable(func) and func.__module__.startswith("bridge.cli."), name


def test_mavsdk_urls_are_answered_with_their_equivalent_and_tcpin_only_listens():
    from sim.wire import urls
    with pytest.raises(urls.UrlError) as exc:
        urls.parse("udp://127.0.0.1:14550")
    msg = str(exc.value)
    assert "MAVSDK" in msg and "udpin:127.0.0.1:14550" in msg and "udpout:127.0.0.1:14550" in msg
    with pytest.raises(urls.UrlError, match=r"write /dev/ttyUSB0,57600"):
        urls.parse("serial:///dev/ttyUSB0:57600")
    with pytest.raises(urls.UrlError, match="does not listen") as exc:
        urls.parse("tcpin:127.0.0.1:5760")
    assert "tcpin" not in str(exc.value).partition("accepted:")[2]
    assert urls.parse("tcpin:127.0.0.1:0", "--listen", tcp_listen=True).kind == "tcpin"
    assert "tcpin:HOST:PORT" in urls.LISTEN_FORMS


def test_one_meaning_per_flag_and_the_old_spellings_still_work_with_a_message(tmp_path):
    from bridge.cli.main import _parse, build_parser

    def parse(*argv):
        import contextlib
        import io
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            args = _parse(build_parser(), [str(a) for a in argv])
        return args, err.getvalue()

    new_and_old = [
        (("report", "r.csv", "--out-dir", "d"), ("report", "r.csv", "--out", "d"), "out", "d"),
        (("campaign", "s.toml", "--out-dir", "d"), ("campaign", "s.toml", "--out", "d"),
         "out", "d"),
        (("bridge", PAPER, "--connect", "udpout:127.0.0.1:9", "--out", "s.csv"),
         ("bridge", PAPER, "--connect", "udpout:127.0.0.1:9", "--state-csv", "s.csv"),
         "state_csv", "s.csv"),
        (("replay", "x.tlog", PAPER), ("replay", "x.tlog", "--config", PAPER), None, PAPER),
        (("report", "x.csv", PAPER, "--out-dir", "d"),
         ("report", "x.csv", "--out-dir", "d", "--config", PAPER), None, PAPER),
    ]
    for new, old, dest, value in new_and_old:
        a, err = parse(*new)
        got = getattr(a, dest) if dest else a.config
        assert got == value and err == "", new
        a, err = parse(*old)
        got = getattr(a, dest) if dest else (a.config or a.config_flag)
        assert got == value, old
        assert len(err.strip().splitlines()) == 1 and "deprecated" in err and "use " in err, old
    # CONFIG after the options is the positional CONFIG of report and replay
    a, _ = parse("report", "x.csv", "--out-dir", "d", PAPER)
    assert a.config == PAPER
    for cmd in ("sim", "bridge", "plant", "sitl", "replay", "report", "bench", "campaign",
                "calibrate"):
        text = build_parser()._subparsers._group_actions[0].choices[cmd].format_help()
        assert "--state-csv" not in text and ("--out-dir" in text or "--out " not in text
                                              or "CSV" in text or "JSON" in text
                                              or "FILE" in text), cmd


def test_version_and_a_file_of_the_wrong_kind_named_as_such(capsys, monkeypatch):
    from cli_helpers import main_in_process
    with pytest.raises(SystemExit) as exc:
        from bridge.cli.main import main
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("vesselguide 0.")
    p = main_in_process(["campaign", PAPER], capsys, monkeypatch, cwd=ROOT)
    assert p.returncode == 2 and "a scenario file (it has [vessel]), not a campaign spec" \
        in p.stderr
    p = main_in_process(["sim", ROOT / "configs/campaign-currents.toml"], capsys, monkeypatch,
                        cwd=ROOT)
    assert p.returncode == 2 and "a campaign spec (it has [campaign]), not a scenario" in p.stderr
