"""Plant and bridge as subprocesses, for fault tests that sitl's orchestration cannot do."""

import os
import signal
import subprocess
import sys

from cli_helpers import ROOT

from bridge.sitl.bundled import _read_ready

PAPER = str(ROOT / "configs" / "paper.toml")


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT))


class Proc:
    def __init__(self, args, stderr_path):
        self.stderr_path = stderr_path
        self._err = open(stderr_path, "w")  # noqa: SIM115
        self.p = subprocess.Popen([sys.executable, "-m", "bridge.cli", *map(str, args)],
                                  stdout=subprocess.PIPE, stderr=self._err, text=True,
                                  env=_env(), stdin=subprocess.DEVNULL)

    def ready(self, timeout=30.0) -> str:
        return _read_ready(self.p, timeout)

    def signal(self, sig=signal.SIGTERM):
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def wait(self, timeout=60.0) -> int:
        try:
            return self.p.wait(timeout=timeout)
        finally:
            self.close()

    def close(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait()
        if self.p.stdout:
            self.p.stdout.close()
        self._err.close()

    @property
    def stderr(self) -> str:
        if not self._err.closed:
            self._err.flush()
        return open(self.stderr_path).read()


def plant(tmp, name, *args, listen="udpin:127.0.0.1:0"):
    return Proc(["plant", PAPER, "--listen", listen, "--truth", tmp / f"{name}.csv", *args],
                tmp / f"{name}.stderr")


def bridge(tmp, name, addr, *args):
    return Proc(["bridge", PAPER, "--connect", f"udpout:{addr}", "--log", tmp / f"{name}.tlog",
                 *args], tmp / f"{name}.stderr")
