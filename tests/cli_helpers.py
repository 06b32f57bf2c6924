"""Run the installed command line in a subprocess, as a user would."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def vesselguide_cmd() -> list[str]:
    script = Path(sys.executable).parent / "vesselguide"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "bridge.cli"]


def run_cli(*args, timeout=120, cwd=None, env=None) -> subprocess.CompletedProcess:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    if env:
        e.update(env)
    return subprocess.run([*vesselguide_cmd(), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd, env=e, stdin=subprocess.DEVNULL)


def stderr_tail(text: str, lines: int = 20) -> str:
    """The last lines of a child's stderr, for an assertion message."""
    tail = "\n".join((text or "").rstrip().splitlines()[-lines:]) or "(empty)"
    return f"child's stderr, last {lines} lines:\n{tail}"


def explain(r: subprocess.CompletedProcess) -> str:
    """Why a CLI run failed: its exit status and the tail of its stderr."""
    return f"exit status {r.returncode}; {stderr_tail(r.stderr)}"


def main_in_process(args, capsys, monkeypatch, cwd=None) -> subprocess.CompletedProcess:
    """``bridge.cli.main.main(args)`` in this process, as a CompletedProcess (the same code as the
    command, without its 0.5 s of start-up); signal handlers are restored afterwards."""
    import signal

    from bridge.cli.main import main

    if cwd is not None:
        monkeypatch.chdir(cwd)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            status = main([str(a) for a in args])
        except SystemExit as exc:  # --help
            status = exc.code or 0
    finally:  # a command that got as far as installing its stop handlers
        for sig, h in handlers.items():
            signal.signal(sig, h)
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), status, out, err)
