"""docs/real-vehicle.md, followed command by command (the commands are read from the page).

Each ``sh`` block after a ``<!-- walkthrough: … -->`` comment is run in a shell in a
folder holding the clone's ``configs/``, with ``vesselguide`` on the PATH and the page's
``$CONFIG`` and ``$VEHICLE``; the comment's words are done in order: ``expect="TEXT"``
(wait until the output holds TEXT), ``operator=arm|disarm`` (play the operator: a ground
station on the firmware's SERIAL1 arms in MANUAL, or disarms), ``stop=ctrl-c`` (SIGINT, as
the user's Ctrl-C: exit 0). ``vehicle``: the step needs the vehicle, a fresh ArduSub SITL
instance at speedup 20 on SERIAL0 (the firmware exits when its SERIAL0 client does);
``setup NAMES``: the block sets the variables the test provides (checked, not run).
Without the firmware the vehicle steps skip, saying where it was looked for.
"""

import os
import re
import shlex
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_helpers import ROOT

PAGE = ROOT / "docs" / "real-vehicle.md"
SPEEDUP = 20.0
STEP = re.compile(r"<!-- walkthrough:(?P<words>[^\n]*?)-->\s*```sh\n(?P<code>.*?)```", re.S)


def steps() -> list[tuple[list[str], str]]:
    """The page's steps: (the comment's words, the block's commands)."""
    return [(shlex.split(m["words"]), m["code"]) for m in STEP.finditer(PAGE.read_text())]


def _workdir(tmp_path: Path) -> tuple[Path, dict]:
    """A folder as the user's clone (configs/), and the environment of the page."""
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    bindir = tmp_path / "bin"
    bindir.mkdir()
    exe = bindir / "vesselguide"
    exe.write_text(f"#!/bin/sh\nexec {shlex.quote(sys.executable)} -m bridge.cli \"$@\"\n")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    env = dict(os.environ, PATH=f"{bindir}{os.pathsep}{os.environ['PATH']}",
               PYTHONPATH=str(ROOT), CONFIG="boat.toml")
    return tmp_path, env


class _Step:
    """One block running in its own shell (its own process group, as a terminal's job)."""

    def __init__(self, code: str, cwd: Path, env: dict, n: int):
        self.out_path = cwd / f"step{n}.out"
        self._out = open(self.out_path, "w")  # noqa: SIM115
        self.p = subprocess.Popen(["bash", "-euo", "pipefail", "-c", code], cwd=cwd, env=env,
                                  stdout=self._out, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def output(self) -> str:
        self._out.flush()
        return self.out_path.read_text()

    def expect(self, text: str, after: int, timeout_s: float = 90.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            at = self.output.find(text, after)
            if at >= 0:
                return at + len(text)
            if self.p.poll() is not None and self.output.find(text, after) < 0:
                break
            time.sleep(0.05)
        raise AssertionError(f"no {text!r} (exit {self.p.poll()}); output:\n"
                             f"{self.output[-3000:]}")

    def finish(self, ctrl_c: bool, timeout_s: float = 120.0) -> int:
        if ctrl_c and self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGINT)
        try:
            return self.p.wait(timeout=timeout_s)
        finally:
            if self.p.poll() is None:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()
            self._out.close()


def _operator(op, action: str) -> None:
    """The operator's ground station ``op`` (the GCS id on SERIAL1, as QGroundControl):
    MANUAL and arm, or disarm."""
    from sim.wire.mav import mavlink

    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    if action == "arm":
        op.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 19)  # MANUAL
        for _ in range(10):  # the first attempts after boot may be refused
            op.mav.command_long_send(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = op.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
            if ack is not None and ack.command == arm and ack.result == 0:
                return
            time.sleep(0.2)
        raise AssertionError("the operator could not arm the vehicle")
    assert action == "disarm", action
    op.mav.command_long_send(1, 1, arm, 0, 0, 21196, 0, 0, 0, 0, 0)


def _run(words: list[str], code: str, cwd: Path, env: dict, n: int, fw=None) -> None:
    step = _Step(code, cwd, env, n)
    at, ctrl_c, op = 0, False, None
    try:
        for word in words:
            key, _, value = word.partition("=")
            if key == "expect":
                at = step.expect(value, at)
            elif key == "operator":
                if op is None:
                    from sim.wire.mav import mavutil
                    op = mavutil.mavlink_connection(fw.url(1), source_system=255,
                                                    source_component=190, autoreconnect=False)
                _operator(op, value)
            elif key == "stop":
                assert value == "ctrl-c", word
                ctrl_c = True
    finally:
        rc = step.finish(ctrl_c)
        if op is not None:
            op.close()
    assert rc in ((0, 130) if ctrl_c else (0,)), f"exit {rc}; output:\n{step.output[-3000:]}"


@pytest.mark.lockstep
def test_the_page_has_its_steps_and_the_setup_sets_what_the_test_provides():
    found = steps()
    assert len(found) >= 8
    setup = [(w, c) for w, c in found if w and w[0] == "setup"]
    assert len(setup) == 1
    names, code = setup[0][0][1:], setup[0][1]
    assert names == ["CONFIG", "VEHICLE"]
    assert sorted(re.findall(r"^export (\w+)=", code, re.M)) == names
    for words, _ in found:  # every word is one the test knows
        for w in [] if words and words[0] == "setup" else words:
            assert w == "vehicle" or w.partition("=")[0] in ("expect", "operator", "stop"), w


def _firmware() -> tuple[Path, Path]:
    from bridge.sitl.firmware import default_dir
    d = default_dir()
    return d, d / "bin" / "ardusub"


def _have_firmware() -> bool:
    binary = _firmware()[1]
    return binary.is_file() and os.access(binary, os.X_OK)


@pytest.mark.slow
def test_the_steps_without_a_vehicle_run_as_written(tmp_path):
    if _have_firmware():
        pytest.skip("the firmware is here: the whole walkthrough runs these steps too")
    cwd, env = _workdir(tmp_path)
    env["VEHICLE"] = "udpin:127.0.0.1:0"
    ran = 0
    for n, (words, code) in enumerate(steps()):
        if words and words[0] in ("setup", "vehicle") or "vehicle" in words:
            continue
        if "bench.tlog" in code or "water1.tlog" in code:
            continue  # they read a vehicle step's log: run with the vehicle below
        _run(words, code, cwd, env, n)
        ran += 1
    assert ran >= 4


@pytest.mark.slow
def test_the_whole_walkthrough_on_ardusub_sitl(tmp_path):
    from bridge.sitl.firmware import ENV_VAR, firmware_for
    from sim.config import load

    d, binary = _firmware()
    if not _have_firmware():
        pytest.skip(f"no ArduSub SITL firmware at {binary} (set {ENV_VAR})")
    cwd, env = _workdir(tmp_path)
    vehicle_steps = 0
    for n, (words, code) in enumerate(steps()):
        if words and words[0] == "setup":
            continue
        if "vehicle" not in words:
            _run(words, code, cwd, env, n)
            continue
        fw = firmware_for(load(ROOT / "configs" / "ardusub-builtin.toml"), autopilot="ardusub",
                          ardupilot_dir=d, work_dir=tmp_path / f"firmware{n}", speedup=SPEEDUP)
        with fw:
            _run(words, code, cwd, dict(env, VEHICLE=fw.url(0)), n, fw)
        vehicle_steps += 1
    assert vehicle_steps == 3
    assert (cwd / "water1-report" / "report.md").is_file()
