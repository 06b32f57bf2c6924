"""Figures with repeats, their targets, and the machine they were measured on."""

from __future__ import annotations

import datetime as _dt
import math
import os
import platform
import statistics
import sys
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Target:
    """``value op target``; ``op`` is "<=" or ">="."""

    op: str
    value: float
    text: str  # as printed, e.g. "≤ 30 µs"

    def met(self, value: float) -> bool:
        return value <= self.value if self.op == "<=" else value >= self.value


@dataclass
class Figure:
    key: str
    label: str
    unit: str
    values: list[float]            # one per repeat
    target: Target | None = None
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        if not self.values:
            raise ValueError(f"figure {self.key}: no values")
        med = statistics.median(self.values)
        out = {
            "label": self.label, "unit": self.unit,
            "min": min(self.values), "median": med, "max": max(self.values),
            "repeats": len(self.values), "values": list(self.values),
        }
        if self.target is not None:
            out["target"] = {"op": self.target.op, "value": self.target.value,
                             "text": self.target.text}
            out["met"] = self.target.met(med)
        out.update(self.extra)
        return out


def percentile(values, q: float) -> float:
    """Linear-interpolated percentile (numpy's default), q in [0, 100]."""
    xs = sorted(values)
    if not xs:
        raise ValueError("no values")
    pos = (len(xs) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def _cpu_model() -> str:
    proc = platform.processor()
    if proc and proc not in ("x86_64", "aarch64", "arm64"):
        return proc
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith(("model name", "hardware", "cpu model")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return proc or "unknown"


def machine() -> dict:
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "platform": platform.platform(),
        "processor": _cpu_model(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu_usable": usable,
        "python_implementation": platform.python_implementation(),
    }


def versions() -> dict:
    import numpy
    out = {"python": sys.version.split()[0], "numpy": numpy.__version__}
    for mod in ("scipy", "pymavlink"):
        try:
            from importlib.metadata import version
            out[mod] = version(mod)
        except Exception:  # noqa: BLE001 - a missing version is not an error here
            out[mod] = None
    return out


def source_revision(root) -> dict:
    """The commit measured and the files that differ from it (read-only git queries)."""
    import subprocess

    def git(*args):
        try:
            p = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                               timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return p.stdout if p.returncode == 0 else None

    head = git("rev-parse", "HEAD")
    status = git("status", "--porcelain")  # "XY path" per line; X may be a space
    return {"commit": head.strip() if head else None,
            "modified": [line[3:] for line in status.splitlines() if line] if status else []}


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
