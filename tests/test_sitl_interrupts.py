"""Stopping `vesselguide sitl` early: every way of stopping stops the plant and the bridge,
writes the partial run marked as interrupted, removes the temporary folder and exits with
128 + the signal's number.

Each test waits for the first progress line on sitl's stderr (an event), not for a time.
"""

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_helpers import ROOT, stderr_tail

PAPER = str(ROOT / "configs" / "paper.toml")


def _children_of_run(marker: str) -> list[int]:
    """Pids of live processes whose command line mentions ``marker`` (our temp folder)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().split()[2]
        except OSError:
            continue
        if marker in cmd and "bridge.cli" in cmd and state != "Z":
            pids.append(int(entry.name))
    return pids


def _start(tmp_path: Path):
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmpdir))
    p = subprocess.Popen(
        [sys.executable, "-m", "bridge.cli", "sitl", PAPER, "--time", "realtime",
         "--speedup", "5", "--duration", "600", "--set", "bridge.status_period_s=0.3",
         "--out", str(tmp_path / "run.csv"), "--summary", str(tmp_path / "summary.json"),
         "--log", str(tmp_path / "run.tlog")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        stdin=subprocess.DEVNULL, start_new_session=True)  # its own group, as in a shell
    return p, tmpdir


def _wait_for_progress(p: subprocess.Popen, timeout_s: float = 60.0) -> str:
    sel = selectors.DefaultSelector()
    sel.register(p.stderr, selectors.EVENT_READ)
    seen = ""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if not sel.select(max(0.0, deadline - time.monotonic())):
                continue
            line = p.stderr.readline()
            if not line:
                break
            seen += line
            if line.startswith("sitl: t = "):
                return seen
    finally:
        sel.close()
    p.kill()
    raise AssertionError(f"no progress line from sitl; stderr so far:\n{seen}")


@pytest.mark.slow
@pytest.mark.parametrize("how, status", [
    ("SIGINT to the process group", 130),
    ("SIGINT to sitl alone", 130),
    ("SIGTERM to sitl", 143),
])
def test_stopping_sitl_stops_children_writes_partial_outputs_and_cleans_up(tmp_path, how,
                                                                          status):
    p, tmpdir = _start(tmp_path)
    try:
        seen = _wait_for_progress(p)
        assert "simulated" in seen and "path error" in seen and "current estimate" in seen
        children = _children_of_run(str(tmpdir))
        assert len(children) == 2, f"expected the plant and the bridge, found {children}"
        if how.endswith("group"):
            os.killpg(p.pid, signal.SIGINT)
        elif how.startswith("SIGINT"):
            p.send_signal(signal.SIGINT)
        else:
            p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    err = seen + err
    assert p.returncode == status, stderr_tail(err)
    assert _children_of_run(str(tmpdir)) == [], "plant or bridge still running"
    assert list(tmpdir.iterdir()) == [], "the temporary folder was left behind"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert 0 < summary["duration_s"] < 600
    rows = (tmp_path / "run.csv").read_text().splitlines()
    assert len(rows) - 1 == round(summary["duration_s"]) + 1  # one row a second, from t = 0
    name = "SIGTERM" if status == 143 else "SIGINT"
    assert f"interrupted by {name}" in err, stderr_tail(err)
    assert (tmp_path / "run.tlog").stat().st_size > 0


@pytest.mark.slow
def test_a_finished_run_is_not_marked_interrupted(tmp_path):
    from cli_helpers import run_cli

    r = run_cli("sitl", PAPER, "--duration", "5", "--out", tmp_path / "run.csv",
                "--summary", tmp_path / "s.json", "--log", tmp_path / "run.tlog")
    assert r.returncode == 0, stderr_tail(r.stderr)
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["interrupted"] is False
    # the encoder and sources actually used, not "config"
    assert (s["encoder"], s["velocity_source"], s["position_source"]) == (
        "manual_control", "water", "local")
    assert s["rms_window_s"] == pytest.approx(5.0)
    assert "RMS error last 100 s" not in r.stdout and "whole run (5 s)" in r.stdout
