"""The child processes of a SITL run: how they are started and how they are stopped.

A child is one of the project's commands (``python -m bridge.cli plant|bridge …``, with
the folder holding ``bridge/`` on its ``PYTHONPATH``, so that a checkout runs without an
install) or the firmware binary. :func:`stop_child` is the one "signal, wait, kill" stop:
what a child that outlives the wait means is the caller's (``timeout_error``: the bridge
of a bundled run that ignores SIGTERM is a failed run; a plant or firmware that does is
only killed). :class:`Tail` reads a child's stderr while it runs, :func:`read_back` once it
has exited, :func:`last_line` is the line a failed child's error message quotes.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path


def cli(command: str) -> list[str]:
    """``[python, -m, bridge.cli, command]``: one of the project's commands as a child."""
    return [sys.executable, "-m", "bridge.cli", command]


def child_env() -> dict[str, str]:
    """This process's environment with the folder holding ``bridge/`` first on PYTHONPATH."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the folder holding bridge/
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    return env


def stop_child(proc: subprocess.Popen | None, *, sig: int = signal.SIGTERM, wait_s: float,
               group: bool = False, timeout_error: Exception | None = None) -> None:
    """Send ``sig``, wait up to ``wait_s``, then SIGKILL (and reap) a child still running.

    Parameters: ``proc`` the child (None or one that has exited: nothing to do); ``group``
    signal its process group (a child started with ``start_new_session``); ``timeout_error``
    raised, after the kill, when the child did not exit within ``wait_s`` (None: killing
    it is all a timeout means).
    """
    if proc is None or proc.poll() is not None:
        return
    _signal(proc, sig, group)
    try:
        proc.wait(timeout=wait_s)
        return
    except subprocess.TimeoutExpired:
        _signal(proc, signal.SIGKILL, group)
        proc.wait()
    if timeout_error is not None:
        raise timeout_error


def kill_child(proc: subprocess.Popen | None) -> None:
    """SIGKILL and reap a child still running (the clean-up after a failed run)."""
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()


def _signal(proc: subprocess.Popen, sig: int, group: bool) -> None:
    with contextlib.suppress(ProcessLookupError):
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)


def last_line(text: str) -> str:
    """The last non-blank line of a child's output, or ``(no output)``."""
    return (text.strip().splitlines() or ["(no output)"])[-1]


def read_back(fh) -> str:
    """All a child has written to ``fh`` (a file opened ``w+`` for its stderr)."""
    fh.flush()
    fh.seek(0)
    return fh.read()


def last_line_of(path: Path) -> str:
    """:func:`last_line` of a file (``(no output)`` if it cannot be read)."""
    try:
        return last_line(path.read_text(errors="replace"))
    except OSError:
        return "(no output)"


class Tail:
    """New complete lines of a file another process appends to."""

    def __init__(self, path: Path):
        self._fh = open(path, encoding="utf-8", errors="replace")  # noqa: SIM115
        self._part = ""

    def lines(self) -> list[str]:
        text = self._part + self._fh.read()
        *done, self._part = text.split("\n")
        return done

    def close(self) -> None:
        self._fh.close()
