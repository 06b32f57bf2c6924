"""Run a command and record its peak RSS: ``python -S rss_wrapper.py OUT.json CMD ARGS…``.

Why a wrapper: a child's ``ru_maxrss`` counts the address space it was forked (or
vforked) from until its ``exec``, so a child spawned straight from a large benchmark
process reports at least the parent's size. This small process forks and execs the
command itself, so only its own few MB can leak into the figure. It forwards SIGTERM
and SIGINT to the command, reaps it with ``os.wait4`` (whose rusage covers the command
and every descendant it waited for), writes ``{"maxrss_kb", "returncode"}`` (and the
CPU times and context switches) to OUT.json and exits with the command's status.
Standard library only (run with ``-S``).
"""

import json
import os
import signal
import sys

WRAPPER = os.path.abspath(__file__)


def wrapped(cmd: list[str], rss_json) -> list[str]:
    """The command line that runs ``cmd`` under this wrapper (parent side)."""
    return [sys.executable, "-S", WRAPPER, str(rss_json), *cmd]


def read_rss_mb(rss_json) -> float | None:
    """The peak RSS [MB] the wrapper recorded, None if it recorded none (parent side)."""
    try:
        with open(rss_json, encoding="utf-8") as fh:
            return json.load(fh)["maxrss_kb"] / 1024.0  # Linux: KiB
    except (OSError, ValueError, KeyError):
        return None


def main() -> int:
    out, cmd = sys.argv[1], sys.argv[2:]
    pid = os.fork()
    if pid == 0:  # the command
        try:
            os.execv(cmd[0], cmd)
        finally:
            os._exit(127)

    def forward(signum, frame):
        try:
            os.kill(pid, signum)
        except ProcessLookupError:
            pass

    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    _, status, ru = os.wait4(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    with open(out, "w", encoding="utf-8") as fh:
        json.dump({"maxrss_kb": ru.ru_maxrss, "returncode": code, "user_s": ru.ru_utime,
                   "sys_s": ru.ru_stime, "voluntary_switches": ru.ru_nvcsw,
                   "involuntary_switches": ru.ru_nivcsw}, fh)
    return code if code >= 0 else 128 - code


if __name__ == "__main__":
    sys.exit(main())
