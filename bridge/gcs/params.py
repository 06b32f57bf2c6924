"""The bridge's parameters over the MAVLink parameter protocol, on its own component.

PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET addressed to the bridge's system
and component are answered with PARAM_VALUE (all REAL32). A PARAM_SET is validated:
a NaN, infinite, non-positive gain or otherwise out-of-range value is refused, the old
value kept and sent back (so the ground station shows the real value), with a
STATUSTEXT saying why. Accepted changes are queued and applied by :meth:`take_changes`
between control steps (the caller rebuilds the controller), logged, and, with a
parameter file, saved to it (``NAME = value`` lines, read back on start).

Names are at most 16 characters, all starting ``VG_``:

================  ===========================================  ============
name              meaning                                      valid
================  ===========================================  ============
VG_ENABLE         1 run the controller, 0 stop (zero thrust)   0 or 1
VG_K1_U/V/R       K1 diagonal (surge, sway, yaw)               (0, 100]
VG_K2_U/V/R       K2 diagonal                                  (0, 1e5]
VG_LAMBDA         λ of the path-parameter law (21)             (0, 100]
VG_BETA           β of (21)                                    (0, 100]
VG_SIGMA_N/E      Σ1, current adaptation gain (0: frozen)      [0, 1]
VG_SPEED_SCL      factor on the speed assignment v_d(γ)        [0.1, 3]
VG_VC_MAX         bound of the current estimate [m/s]          (0, 20]
VG_TLM_TMO        telemetry timeout [s]                        [0.05, 30]
VG_MIS_TMO        mission protocol timeout per request [s]     [0.1, 30]
================  ===========================================  ============
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path as FsPath

from sim.wire.mav import mavlink

PREFIX = "VG_"
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamDef:
    name: str
    lo: float
    hi: float
    lo_open: bool = False  # lo itself refused (a gain must be positive)
    integer: bool = False
    doc: str = ""

    def check(self, v: float) -> str | None:
        """None if valid, else why not."""
        if not math.isfinite(v):
            return "not a finite number"
        if self.integer and v != round(v):
            return "must be a whole number"
        if v < self.lo or (self.lo_open and v == self.lo) or v > self.hi:
            lo = "(" if self.lo_open else "["
            return f"must be within {lo}{self.lo:g}, {self.hi:g}]"
        return None


DEFS = (
    ParamDef("VG_ENABLE", 0, 1, integer=True, doc="1 run the controller, 0 stop"),
    *(ParamDef(f"VG_K1_{a}", 0, 100, True, doc=f"K1 {a}") for a in "UVR"),
    *(ParamDef(f"VG_K2_{a}", 0, 1e5, True, doc=f"K2 {a}") for a in "UVR"),
    ParamDef("VG_LAMBDA", 0, 100, True, doc="lambda of (21)"),
    ParamDef("VG_BETA", 0, 100, True, doc="beta of (21)"),
    ParamDef("VG_SIGMA_N", 0, 1, doc="Sigma1 north"),
    ParamDef("VG_SIGMA_E", 0, 1, doc="Sigma1 east"),
    ParamDef("VG_SPEED_SCL", 0.1, 3, doc="factor on v_d"),
    ParamDef("VG_VC_MAX", 0, 20, True, doc="bound of |v_c hat| [m/s]"),
    ParamDef("VG_TLM_TMO", 0.05, 30, doc="telemetry timeout [s]"),
    ParamDef("VG_MIS_TMO", 0.1, 30, doc="mission protocol timeout [s]"),
)
assert all(len(d.name) <= 16 and d.name.startswith(PREFIX) for d in DEFS)
BY_NAME = {d.name: d for d in DEFS}


def f32(v: float) -> float:
    """What a float32 PARAM_VALUE field holds of ``v`` (the value a GCS is shown)."""
    import struct
    return struct.unpack("<f", struct.pack("<f", v))[0]


def param_name(raw) -> str:
    """A parameter id field (bytes or str, NUL-padded to 16) → its name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()


class ParamError(Exception):
    """A bad parameter file, as one line."""


class ParamServer:
    """Parameter values, the protocol, and pending changes.

    ``values`` start from the configuration (:func:`values_from` in bridge/gcs/frontend.py); a
    parameter file, if given and present, overrides them (each value validated).
    """

    def __init__(self, values: dict[str, float], system_id: int, component_id: int,
                 log: Callable[[str], None] = lambda line: None,
                 file: str | None = None):
        missing = [d.name for d in DEFS if d.name not in values]
        if missing:
            raise ValueError(f"no initial value for {', '.join(missing)}")
        self.values = {d.name: float(values[d.name]) for d in DEFS}
        self.sysid, self.compid = system_id, component_id
        self.log = log
        self.file = file
        self.pending: dict[str, float] = {}
        self.refused = 0
        if file and FsPath(file).exists():
            for name, v in load_file(file).items():
                if f32(self.values[name]) != v:
                    self.values[name] = v
                    self.pending[name] = v
            self.log(f"parameters read from {file}")

    def addressed(self, msg) -> bool:
        return (getattr(msg, "target_system", None) in (self.sysid, 0)
                and getattr(msg, "target_component", None) in (self.compid, 0))

    def value_msg(self, name: str):
        i = [d.name for d in DEFS].index(name)
        return mavlink.MAVLink_param_value_message(
            name.encode(), f32(self.values[name]), REAL32, len(DEFS), i)

    def handle(self, msg) -> list:
        """Answer a PARAM_* message addressed to this component (else [])."""
        typ = msg.get_type()
        if typ not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return []
        if not self.addressed(msg):
            return []
        if typ == "PARAM_REQUEST_LIST":
            return [self.value_msg(d.name) for d in DEFS]
        if typ == "PARAM_REQUEST_READ":
            if 0 <= msg.param_index < len(DEFS):
                return [self.value_msg(DEFS[msg.param_index].name)]
            name = param_name(msg.param_id)
            return [self.value_msg(name)] if name in BY_NAME else []
        name = param_name(msg.param_id)
        if name not in BY_NAME:
            if self.compid == msg.target_component:
                self.log(f"PARAM_SET of unknown parameter {name!r} ignored")
            return []
        return self.set(name, float(msg.param_value))

    def set(self, name: str, v: float) -> list:
        """Validate and queue a change; returns PARAM_VALUE (+ STATUSTEXT if refused)."""
        from sim.wire.codecs import statustext

        why = BY_NAME[name].check(v)
        if why is None:
            why = self.cross_check(name, v)
        if why is not None:
            self.refused += 1
            self.log(f"PARAM_SET {name} = {v:g} refused: {why}; kept {self.values[name]:g}")
            return [self.value_msg(name),
                    statustext(f"vesselguide: {name} {v:g} refused: {why}"[:50],
                               mavlink.MAV_SEVERITY_WARNING)]
        v = f32(v)
        if v != f32(self.values[name]):  # a GCS echoing the value shown: no change
            self.values[name] = v
            self.pending[name] = v
            self.log(f"PARAM_SET {name} = {v:g} accepted (applied before the next step)")
        return [self.value_msg(name)]

    def cross_check(self, name: str, v: float) -> str | None:
        """Hook for checks across parameters (none yet)."""
        return None

    def take_changes(self) -> dict[str, float]:
        """The accepted changes since the last call; saves the file if there were any."""
        ch, self.pending = self.pending, {}
        if ch and self.file:
            try:
                save_file(self.file, self.values)
            except OSError as exc:
                self.log(f"could not save parameters to {self.file}: {exc}")
        return ch


def save_file(path: str, values: dict[str, float]) -> None:
    """``NAME = value`` lines, written atomically."""
    from sim.output import atomic_write

    atomic_write(path, "# vesselguide bridge parameters (written on every accepted PARAM_SET)\n"
                 + "".join(f"{d.name} = {values[d.name]!r}\n" for d in DEFS))


def load_file(path: str) -> dict[str, float]:
    """Read a parameter file; ParamError (one line) on an unknown name or a bad value.
    MAVProxy's ``param save`` format (``NAME value``) is accepted too."""
    out: dict[str, float] = {}
    try:
        lines = FsPath(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamError(f"{path}: cannot read: {exc}") from None
    for n, line in enumerate(lines, start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace("=", " ").replace(",", " ").split()
        if len(parts) != 2:
            raise ParamError(f"{path}: line {n}: expected NAME = VALUE")
        name, raw = parts
        if name not in BY_NAME:
            raise ParamError(f"{path}: line {n}: unknown parameter {name}")
        try:
            v = float(raw)
        except ValueError:
            raise ParamError(f"{path}: line {n}: {name}: not a number: {raw}") from None
        why = BY_NAME[name].check(v)
        if why:
            raise ParamError(f"{path}: line {n}: {name} = {v:g}: {why}")
        out[name] = f32(v)
    return out
