"""Scenario files (TOML): load, validate once, and build the frozen objects.

Units are in the key names; angles are in degrees only here and converted on load.
Every problem is reported as one :class:`ConfigError` line naming the file and the
key, e.g. ``configs/x.toml: controller.K2: must be three positive numbers`` (or the
``--set`` it came from).

Every key a reader accepts is declared next to the reader with :func:`describe` (unit and
one line of meaning; the default is the one the reader passes): :data:`KEYS` holds them
for every section, here and in the other readers (``sim.plant_config``, ``sim.estimation``,
``sim.thrusters``, ``sim.wire.calibration``, ``sim.wire.mission``, ``bridge.core.settings``,
``bridge.gcs.frontend``, ``bridge.sitl.firmware``). A load with ``record=True`` keeps every
key the readers read (:class:`Reading`): ``vesselguide config show`` prints them, and the
typo hints of :meth:`_Section.finish` and :meth:`_Section.get` draw on the declarations.
A campaign spec given where a scenario is expected is named as such.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path as FsPath
from typing import Any

from controller.adaptive import OBSERVER_DECAY_DEFAULT, AdaptivePathFollower, Gains
from controller.model import AXES, CoriolisModel, DampingTerm, VesselModel, parse_term_name
from controller.paths import (
    Circle,
    ConstantSpeed,
    LemniscateBernoulli,
    LemniscateGerono,
    SinusoidalSpeed,
    StraightLine,
    nearest_gamma,
    period,
)
from controller.registry import DEFAULT as DEFAULT_CONTROLLER
from controller.registry import names as controller_names
from controller.registry import refusal as controller_refusal
from sim.scenario import Scenario

from .wire.codecs import RcMapping

DEFAULT_ORIGIN = (38.7369, -9.1427)  # Lisbon (Instituto Superior Técnico), a harmless default


class ConfigError(Exception):
    """A configuration problem, already phrased as one line for the user."""


_MISSING = object()

#: Every key a reader accepts: section -> key -> (unit, meaning[, default as text]). An
#: array of tables is named with ``[]`` (``vessel.damping[]``); the key ``*`` stands for
#: keys named by the data (a damping term's name); section ``""`` lists the sections.
KEYS: dict[str, dict[str, tuple[str, ...]]] = {}


def describe(section: str, keys: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
    """Declare the keys a reader of ``section`` accepts (see :data:`KEYS`); returns them.

    Each value is ``(unit, meaning)`` or ``(unit, meaning, default)`` where the reader
    passes no default it could report (a key read only when present)."""
    KEYS.setdefault(section, {}).update(keys)
    return keys


def section_name(prefix: str) -> str:
    """The :data:`KEYS` name of a section prefix: ``vessel.damping[2]`` -> ``vessel.damping[]``."""
    import re
    return re.sub(r"\[\d+\]", "[]", prefix)


def description(dotted: str) -> tuple[str, ...] | None:
    """The declaration of a dotted key (``controller.K2``), or None if it has none."""
    sec, _, k = dotted.rpartition(".")
    if "[" in k and "." not in dotted:  # a top-level array item, e.g. "thruster[0]"
        return None
    table = KEYS.get(section_name(sec), {})
    return table.get(k) or table.get("*")


def undescribed(readings) -> list[str]:
    """The keys among ``readings`` that no reader declared (tests/test_config_keys.py)."""
    return sorted({r.key for r in readings if description(r.key) is None
                   and not (r.table and section_name(r.key) in KEYS)})


@dataclass(frozen=True)
class Reading:
    """One key a reader read: its dotted name, the value used, the default the reader
    offered (:data:`REQUIRED` if none) and where the value came from (``file``,
    ``--set`` or ``default``); ``table`` for a section."""

    key: str
    value: Any
    default: Any
    origin: str
    table: bool = False


REQUIRED = "required"


class _Section:
    """A view of one TOML table that knows its dotted name, for error messages."""

    def __init__(self, source: str, data: dict, prefix: str,
                 set_keys: frozenset[str] = frozenset(), readings: list | None = None):
        self.source, self.data, self.prefix = source, data, prefix
        self.set_keys = set_keys  # dotted keys given with --set, to name them in errors
        self.readings = readings  # a list to record every Reading in, or None
        self.used: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def child(self, data: dict, prefix: str) -> _Section:
        """A view of a nested table (an array item), sharing the --set keys and readings."""
        return _Section(self.source, data, prefix, self.set_keys, self.readings)

    def given_by_set(self, dotted: str) -> str | None:
        """The --set key that gave ``dotted`` (itself, a table above it or a key in it)."""
        for s in sorted(self.set_keys):
            if s == dotted or dotted.startswith(s + ".") or s.startswith(dotted + "."):
                return s
        return None

    def fail(self, k: str | None, msg: str) -> ConfigError:
        where = self.key(k) if k else (self.prefix or "(top level)")
        given = self.given_by_set(where) if k else None
        if given:
            return ConfigError(f"--set {given} (over {self.source}): {where}: {msg}")
        return ConfigError(f"{self.source}: {where}: {msg}")

    def known(self) -> list[str]:
        """The keys this section accepts: those read so far and those declared."""
        declared = [k for k in KEYS.get(section_name(self.prefix), {}) if k != "*"]
        return sorted(set(self.used) | set(declared))

    def get(self, k: str, default: Any = _MISSING) -> Any:
        self.used.add(k)
        if k not in self.data:
            if default is _MISSING:
                raise self.fail(k, "missing key" + self._typo_of(k))
            self._record(k, default, default, "default")
            return default
        v = self.data[k]
        if self.readings is not None:
            self._record(k, v, default, "--set" if self.given_by_set(self.key(k)) else "file")
        return v

    def _typo_of(self, k: str) -> str:
        """A hint for a missing key: a key given here, read by nobody, that is close to it."""
        spare = [x for x in self.data if x not in self.used and x not in self.known()]
        close = difflib.get_close_matches(k, spare, n=1, cutoff=0.6)
        return f"; {self.key(close[0])} is given: a typo of {k}?" if close else ""

    def _record(self, k: str, value: Any, default: Any, origin: str) -> None:
        if self.readings is not None:
            self.readings.append(Reading(self.key(k), value,
                                         REQUIRED if default is _MISSING else default, origin))

    def number(self, k: str, default: Any = _MISSING, *, positive: bool = False,
               non_negative: bool = False) -> float:
        v = self.get(k, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(k, f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.fail(k, "must be finite")
        if positive and v <= 0.0:
            raise self.fail(k, f"must be positive, got {v:g}")
        if non_negative and v < 0.0:
            raise self.fail(k, f"must not be negative, got {v:g}")
        return v

    def numbers(self, k: str, n: int, default: Any = _MISSING, *, positive: bool = False,
                non_negative: bool = False) -> tuple[float, ...]:
        v = self.get(k, default)
        if not isinstance(v, list) or len(v) != n:
            raise self.fail(k, f"must be a list of {n} numbers, got {v!r}")
        out = []
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise self.fail(k, f"must be a list of {n} finite numbers, got {v!r}")
            if positive and x <= 0.0:
                raise self.fail(k, f"must be {n} positive numbers, got {v!r}")
            if non_negative and x < 0.0:
                raise self.fail(k, f"must be {n} non-negative numbers, got {v!r}")
            out.append(float(x))
        return tuple(out)

    def integer(self, k: str, default: Any = _MISSING, *, minimum: int | None = None,
                maximum: int | None = None) -> int:
        v = self.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(k, f"must be a whole number, got {v!r}")
        if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
            raise self.fail(k, f"must be within {minimum}..{maximum}, got {v}")
        return v

    def string(self, k: str, default: Any = _MISSING, choices: tuple[str, ...] = ()) -> str:
        v = self.get(k, default)
        if not isinstance(v, str):
            raise self.fail(k, f"must be a string, got {v!r}")
        if choices and v not in choices:
            raise self.fail(k, f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def boolean(self, k: str, default: Any = _MISSING) -> bool:
        v = self.get(k, default)
        if not isinstance(v, bool):
            raise self.fail(k, f"must be true or false, got {v!r}")
        return v

    def table(self, k: str, default: Any = _MISSING) -> _Section:
        v = self.get(k, default)
        if not isinstance(v, dict):
            raise self.fail(k, "must be a table")
        if self.readings:
            self.readings[-1] = replace(self.readings[-1], table=True)
        return _Section(self.source, v, self.key(k), self.set_keys, self.readings)

    def finish(self) -> None:
        """Reject keys nobody read: a typo must not silently fall back to a default.

        The message suggests the closest key this section knows (the reader asked for
        every key it accepts, defaulted or not), and says when the key came from --set.
        """
        extra = sorted(set(self.data) - self.used)
        if not extra:
            return
        k = extra[0]
        dotted = self.key(k)
        close = difflib.get_close_matches(k, self.known(), n=1, cutoff=0.6)
        hint = f"; did you mean {self.key(close[0])}?" if close else ""
        if k in KEYS.get(section_name(self.prefix), {}):  # a key of another branch
            hint = (" here: a key of this section read only with another type, or in place "
                    "of a key given")
        given = [s for s in sorted(self.set_keys) if s == dotted or s.startswith(dotted + ".")]
        if given:
            raise ConfigError(f"--set {given[0]}: {dotted}: unknown key{hint}")
        raise self.fail(k, "unknown key" + hint)



describe("", {
    "vessel": ("", "the vessel model (8): mass, Coriolis, damping terms, actuator limits"),
    "current": ("", "the ocean current v_c: constant, drifting or tidal"),
    "path": ("", "the path to follow: a curve, or a mission file (type waypoints)"),
    "speed": ("", "the speed assignment v_d(gamma) along the path"),
    "controller": ("", "the law's gains (15, 21, 24), bounds, rate and the controller type"),
    "initial": ("", "the true initial state of the vessel and the initial estimates"),
    "simulation": ("", "plant rate, duration and output period of sim and sitl"),
    "origin": ("", "latitude and longitude of the local NED frame's origin"),
    "rc_override": ("", "the RC channels of the rc_override encoder"),
    "bridge": ("", "the bridge daemon: ids, encoder, sources, timeouts, gate, limits"),
    "plant": ("", "the bundled plant as a MAVLink vehicle: ids, rates, noise, link"),
    "observer": ("", "the observer velocity source (an EKF on GNSS and heading)"),
    "autopilot": ("", "ArduPilot SITL firmware: model and parameters (sitl --autopilot)"),
    "gcs": ("", "missions and ground-station control"),
    "thrusters": ("", "the thruster layout of plant --ardupilot-json"),
})

#: [path] type = "waypoints", read by sim.wire.mission.config_path (which does not import
#: this module): its keys are declared here
WAYPOINT_KEYS = describe("path", {
    "file": ("", "waypoints: a .plan, .waypoints or .csv mission, relative to the config; "
                 "needs [origin]"),
    "speed_m_s": ("m/s", "waypoints: speed where the mission sets none"),
    "min_spacing_m": ("m", "waypoints: closer ones are refused as duplicates"),
    "min_turn_radius_m": ("m", "waypoints: tighter turns are refused"),
    "max_range_m": ("m", "waypoints: farther ones (from the origin) are refused"),
    "close_tol_m": ("m", "waypoints: a mission ending this close to its start is a loop"),
    "blend_m": ("m", "waypoints: a speed change blends in over this much of gamma"),
    "resample_m": ("m", "waypoints: knots of the re-fitted spline at most this far apart"),
    "shape": ("", "waypoints: legs (straight legs joined by C2 turns, controller/legs.py) or "
                  "spline (an interpolating curve)"),
    "turn_radius_m": ("m", "waypoints, legs: the turns' radius", "2 x min_turn_radius_m"),
    "turn_transition_m": ("m", "waypoints, legs: length of each curvature transition",
                          "turn_radius_m / 2"),
})

PATH_TYPES = ("lemniscate_bernoulli", "lemniscate_gerono", "circle", "line", "waypoints")
SPEED_TYPES = ("constant", "sinusoid")


@dataclass(frozen=True)
class Config:
    """A loaded scenario file: the scenario, plus the settings of the other sections.

    ``origin`` is the latitude/longitude [deg] of the local NED origin from ``[origin]``
    (None without that section: the bridge then takes the vehicle's first fix, the
    plant publishes about :data:`DEFAULT_ORIGIN`); ``rc`` the RC_CHANNELS_OVERRIDE mapping
    shared by bridge and plant;
    ``sections`` the raw ``[bridge]`` and ``[plant]`` tables, validated by their readers
    through :func:`section`.
    """

    source: str
    scenario: Scenario
    origin: tuple[float, float] | None = None
    rc: RcMapping = RcMapping()
    sections: dict[str, dict] = field(default_factory=dict)
    set_keys: frozenset[str] = frozenset()  # the dotted keys given with --set
    notes: tuple[str, ...] = ()  # e.g. mission items skipped
    #: with ``load(..., record=True)``: every key read so far (the other sections' readers
    #: add theirs when they read), for ``vesselguide config show``; None otherwise
    readings: list[Reading] | None = field(default=None, compare=False, repr=False)

    def section(self, name: str) -> _Section:
        """A validating view of a raw section (empty if absent); call ``finish()`` after."""
        return _Section(self.source, self.sections.get(name, {}), name, self.set_keys,
                        self.readings)


def load(path: str | FsPath, overrides: Sequence[str] = (), *, record: bool = False) -> Config:
    """Read and validate a scenario file. Raises ConfigError (one line) on any problem.

    ``overrides`` are ``KEY=VALUE`` strings (``controller.K2=[150,150,150]``) applied
    before validation; VALUE is a TOML value, or a bare string.
    """
    src = str(path)
    try:
        text = FsPath(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{src}: not UTF-8 text") from None
    return loads(text, source=src, overrides=overrides, record=record)


#: a TOML float without underscores (a decimal point or an exponent, or both)
_TOML_FLOAT = re.compile(r"[+-]?(?:0|[1-9][0-9]*)(?:\.[0-9]+(?:[eE][+-]?[0-9]+)?|[eE][+-]?[0-9]+)")


def apply_overrides(data: dict, overrides: Sequence[str], source: str) -> frozenset[str]:
    """Set dotted keys in parsed TOML data, in place (see :func:`load`); return the keys."""
    keys = []
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{source}: --set {item!r}: expected KEY=VALUE")
        raw = raw.strip()
        if _TOML_FLOAT.fullmatch(raw):  # a campaign's drawn number: what tomllib gives
            value = float(raw)          # for it (it calls float() on the same text)
        else:
            try:
                value = tomllib.loads(f"v = {raw}")["v"]
            except tomllib.TOMLDecodeError:
                value = raw
        node = data
        parts = [p.strip().strip('"') for p in key.split(".")]
        for p in parts[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"{source}: --set {key}: {p} is not a table")
            node = nxt
        node[parts[-1]] = value
        keys.append(".".join(parts))
    return frozenset(keys)


#: sections of a campaign spec (bridge.analysis.campaign.spec), never of a scenario
CAMPAIGN_SECTIONS = ("campaign", "grid", "random")


@lru_cache(maxsize=8)
def _parsed(text: str) -> dict:
    """``tomllib.loads(text)``, kept: a campaign loads one base text once per run (with
    its own overrides), and parsing it was the largest part of a run's set-up. Never
    handed out: :func:`_copy` of it is (overrides and readers may change their copy)."""
    return tomllib.loads(text)


def _copy(obj):
    """A copy of parsed TOML data: its tables and arrays new, its values (str, numbers,
    booleans, dates: immutable) shared."""
    if isinstance(obj, dict):
        return {k: _copy(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_copy(v) for v in obj]
    return obj


def loads(text: str, source: str = "<config>", overrides: Sequence[str] = (), *,
          record: bool = False) -> Config:
    try:
        data = _copy(_parsed(text))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    spec = [k for k in CAMPAIGN_SECTIONS if k in data]
    if spec and "vessel" not in data:
        raise ConfigError(f"{source}: a campaign spec (it has [{spec[0]}]), not a scenario "
                          "file (which has [vessel], [path], [controller] …, as "
                          "configs/paper.toml): give it to vesselguide campaign")
    set_keys = apply_overrides(data, overrides, source)
    readings: list[Reading] | None = [] if record else None
    top = _Section(source, data, "", set_keys, readings)
    model = _vessel(top.table("vessel"))
    current_ned, current_model = _current(top.table("current"))
    psec = top.table("path")
    speed = _speed(top.table("speed"))
    path_notes: list[str] = []
    if psec.data.get("type") == "waypoints":  # a mission file (issue 13): sim/wire/mission.py
        # (its keys: WAYPOINT_KEYS)
        from .wire.mission import config_path
        path, speed, path_notes = config_path(psec, data.get("origin"), source,
                                              getattr(speed, "v0_m_s", 0.5))
    else:
        path = _path(psec)
    csec = top.table("controller")
    unknown = model.unknown_names
    gains = _gains(csec, unknown)
    vc_max = csec.number("vc_hat_max_m_s", 5.0, positive=True)
    init = top.table("initial")
    est = init.table("estimates")
    phi_tab = est.table("phi_hat", {})
    phi_hat0 = tuple(phi_tab.number(n) for n in unknown)
    btab = csec.table("phi_hat_bounds", {})
    bounds = []
    for n, p0, c in zip(unknown, phi_hat0, model.phi_u, strict=True):
        # default: the sign of the nominal coefficient (dissipative damping stays
        # dissipative: [−100 |φ̂(0)|, 0] for a negative one), and ±100 |φ̂(0)| on the other
        # side, wide enough never to act in the paper's example
        wide = 100.0 * abs(p0) if p0 != 0.0 else math.inf
        dlo, dhi = (-wide, 0.0) if c < 0.0 else (0.0, wide) if c > 0.0 else (-wide, wide)
        if dlo == dhi:  # φ̂(0) = 0 and a signed coefficient
            dlo, dhi = (-math.inf, 0.0) if c < 0.0 else (0.0, math.inf)
        lo, hi = btab.numbers(n, 2) if n in btab.data else (dlo, dhi)
        if not lo < hi:
            raise btab.fail(n, f"must be [low, high] with low < high, got {[lo, hi]}")
        bounds.append((lo, hi))
    extra = sorted(set(btab.data) - set(unknown))
    if extra:
        raise btab.fail(extra[0], "not an uncertain damping term of [vessel]")
    vd_sup = speed_bound(speed)
    gd_max = csec.number("gamma_dot_max_m_s", max(1.0, 3.0 * vd_sup), positive=True)
    if not gd_max > vd_sup:
        raise csec.fail("gamma_dot_max_m_s", f"must exceed the largest speed assignment "
                                             f"|v_d| = {vd_sup:g} m/s, got {gd_max:g}")
    # the current's estimate: (24a) (0, the paper's) or the kinematic observer of v_c
    # and v̇_c with its error polynomial (s + p)³ (docs/varying-currents.md)
    p_obs = csec.number("current_observer_rad_s", 0.0, non_negative=True)
    reset = csec.number("current_observer_reset_m", 5.0, positive=True)
    p_start = csec.number("current_observer_start_rad_s", 0.0, non_negative=True)
    decay = csec.number("current_observer_decay", OBSERVER_DECAY_DEFAULT, positive=True)
    form = csec.string("form", "projected", CONTROLLER_FORMS)
    if form == "published":  # the law as published: no projection acting
        given = [k for k in ("vc_hat_max_m_s", "phi_hat_bounds", "gamma_dot_max_m_s")
                 if k in csec.data]
        if given:
            raise csec.fail(given[0], 'is a projection bound; form = "published" has none')
    try:
        ctrl = AdaptivePathFollower(model, path, speed, gains, vc_max, tuple(bounds),
                                    gamma_dot_max=gd_max, current_observer_rad_s=p_obs,
                                    observer_start_rad_s=p_start, observer_decay=decay,
                                    observer_reset_m=reset)
        if form == "published":
            ctrl = ctrl.published()
    except ValueError as exc:
        raise csec.fail(None, str(exc)) from None

    xp0 = (init.number("x_m"), init.number("y_m"), math.radians(init.number("psi_deg")),
           init.number("u_m_s", 0.0), init.number("v_m_s", 0.0),
           math.radians(init.number("r_deg_s", 0.0)))
    vc_hat0 = (est.number("vc_hat_north_m_s"), est.number("vc_hat_east_m_s"))
    phi_tab.finish()
    est.finish()
    init.finish()

    g0 = csec.get("gamma0_m", 0.0)
    if g0 == "nearest":
        gamma0 = nearest_gamma(path, xp0[0], xp0[1], *_gamma_range(path))
    elif isinstance(g0, (int, float)) and not isinstance(g0, bool) and math.isfinite(g0):
        gamma0 = float(g0)
    else:
        raise csec.fail("gamma0_m", f"must be a number or \"nearest\", got {g0!r}")
    rate = csec.number("rate_hz", 20.0, positive=True)
    under = _under_gains(csec.table("underactuated", {}), unknown) \
        if "underactuated" in csec.data else None
    csec.used.add("underactuated")
    ctype = csec.string("type", DEFAULT_CONTROLLER, controller_names())
    why = controller_refusal(ctype, model)
    if why:
        raise csec.fail("type", why)
    csec.finish()

    sim = top.table("simulation", {})
    try:
        scenario = Scenario(
            model=model, current_ned=current_ned, initial_plant_state=xp0, controller=ctrl,
            initial_controller_state=ctrl.initial_state(vc_hat0, phi_hat0, gamma0,
                                                        xp0[:2]),
            control_rate_hz=rate,
            plant_rate_hz=sim.number("plant_rate_hz", 100.0, positive=True),
            duration_s=sim.number("duration_s", 600.0, positive=True),
            sample_period_s=sim.number("sample_period_s", 1.0, positive=True),
            current_model=current_model, controller_type=ctype, under_gains=under,
        )
        scenario.plant_steps_per_control  # noqa: B018  (validates the rate ratio)
    except ValueError as exc:
        raise sim.fail(None, str(exc)) from None
    sim.finish()

    origin = None
    if "origin" in data:
        osec = top.table("origin")
        origin = (osec.number("lat_deg"), osec.number("lon_deg"))
        if abs(origin[0]) > 89.0 or abs(origin[1]) > 180.0:
            raise osec.fail(None, f"latitude must be within ±89 and longitude ±180 deg, got "
                                  f"{origin}")
        osec.finish()
    rsec = top.table("rc_override", {})
    try:
        rc = RcMapping(
            surge_channel=rsec.integer("surge_channel", 3),
            sway_channel=rsec.integer("sway_channel", 4),
            yaw_channel=rsec.integer("yaw_channel", 1),
            trim_us=rsec.integer("trim_us", 1500), range_us=rsec.integer("range_us", 500),
            surge_steps=rsec.integer("surge_steps", 0), sway_steps=rsec.integer("sway_steps", 0),
            yaw_steps=rsec.integer("yaw_steps", 0))
    except ValueError as exc:
        raise rsec.fail(None, str(exc)) from None
    rsec.finish()

    # Sections read by other layers (bridge daemon, plant endpoint) are kept raw and
    # validated by their readers; anything else is a typo.
    others = {}
    for name in ("bridge", "plant", "observer", "autopilot", "gcs", "thrusters"):
        if name in data:
            others[name] = top.table(name).data
    top.finish()
    return Config(source=source, scenario=scenario, origin=origin, rc=rc, sections=others,
                  set_keys=set_keys, notes=tuple(path_notes), readings=readings)



describe("vessel", {
    "m_u_kg": ("kg", "surge entry of the (rigid-body plus added) mass matrix M"),
    "m_v_kg": ("kg", "sway entry of M"),
    "I_r_kg_m2": ("kg m^2", "yaw entry of M"),
    "mass_matrix_si": ("SI", "the full 3x3 M instead of the three diagonal keys", "none"),
    "coriolis": ("", "C(nu_r): paper or fossen (controller/model.py)"),
    "tau_max_surge_N": ("N", "surge force limit: the controller saturates there"),
    "tau_max_sway_N": ("N", "sway force limit"),
    "tau_max_yaw_N_m": ("N m", "yaw moment limit"),
    "damping": ("", "one [[vessel.damping]] table per damping term"),
    "actuated": ("", "the axes with force, of surge, sway, yaw (docs/underactuated.md)",
                 "all three"),
})
describe("vessel.damping[]", {
    "name": ("", "<row>_<regressor>: row X, Y or N; regressor u, |u|u, v, |v|v, |r|v, r, "
                 "|r|r, v*v"),
    "coefficient": ("SI", "the true coefficient (the plant's)"),
    "known": ("", "false: an uncertain term the controller estimates (24b)"),
})


def _vessel(sec: _Section) -> VesselModel:
    if "mass_matrix_si" in sec.data:
        rows = sec.get("mass_matrix_si")
        if (not isinstance(rows, list) or len(rows) != 3
                or not all(isinstance(r, list) and len(r) == 3 for r in rows)
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           for r in rows for x in r)):
            raise sec.fail("mass_matrix_si", "must be a 3x3 list of numbers")
        M = tuple(tuple(float(x) for x in r) for r in rows)
    else:
        M = ((sec.number("m_u_kg", positive=True), 0.0, 0.0),
             (0.0, sec.number("m_v_kg", positive=True), 0.0),
             (0.0, 0.0, sec.number("I_r_kg_m2", positive=True)))
    coriolis = sec.string("coriolis", "paper", tuple(c.value for c in CoriolisModel))
    tau_max = (sec.number("tau_max_surge_N", positive=True),
               sec.number("tau_max_sway_N", positive=True),
               sec.number("tau_max_yaw_N_m", positive=True))
    act = sec.get("actuated", list(AXES))
    if (not isinstance(act, list) or not act or not all(isinstance(a, str) for a in act)
            or any(a not in AXES for a in act) or len(set(act)) != len(act)):
        raise sec.fail("actuated", f"must be a list of distinct axes out of "
                                   f"{', '.join(AXES)}, got {act!r}")
    raw_terms = sec.get("damping")
    if not isinstance(raw_terms, list) or not raw_terms:
        raise sec.fail("damping", "must be a non-empty array of tables [[vessel.damping]]")
    terms = []
    for i, raw in enumerate(raw_terms):
        if not isinstance(raw, dict):
            raise sec.fail(f"damping[{i}]", "must be a table")
        t = sec.child(raw, f"{sec.prefix}.damping[{i}]")
        name = t.string("name")
        try:
            parse_term_name(name)
        except ValueError as exc:
            raise t.fail("name", str(exc)) from None
        terms.append(DampingTerm(name, t.number("coefficient"), t.boolean("known")))
        t.finish()
    sec.finish()
    try:
        return VesselModel(M, tuple(terms), CoriolisModel(coriolis), tau_max, tuple(act))
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None


#: [controller] form: "projected" (the default: v̂_c, φ̂ and γ̇ in their boxes,
#: docs/robustness.md) or "published" (the paper's law, no projection)
CONTROLLER_FORMS = ("projected", "published")
CURRENT_TYPES = ("constant", "drift", "tidal", "step")

describe("current", {
    "type": ("", "constant, drift, tidal or step (sim/current.py)"),
    "north_m_s": ("m/s", "v_c(0), north component"),
    "east_m_s": ("m/s", "v_c(0), east component"),
    "speed_rate_m_s_per_min": ("m/s/min", "drift: linear change of the speed"),
    "rotation_rate_deg_per_min": ("deg/min", "drift: linear rotation of the direction"),
    "gauss_markov_speed_std_m_s": ("m/s", "drift: Gauss-Markov perturbation of the speed"),
    "gauss_markov_direction_std_deg": ("deg", "drift: Gauss-Markov perturbation of the "
                                              "direction"),
    "gauss_markov_time_constant_s": ("s", "drift: the perturbations' time constant"),
    "gauss_markov_span_s": ("s", "drift: the span the seeded perturbation is drawn over"),
    "seed": ("", "drift: the perturbation's seed"),
    "rotation_period_s": ("s", "tidal: one full turn of the direction"),
    "speed_amplitude_m_s": ("m/s", "tidal: amplitude of the speed's variation"),
    "step_time_s": ("s", "step: the time the current jumps"),
    "step_north_m_s": ("m/s", "step: the jump, north component"),
    "step_east_m_s": ("m/s", "step: the jump, east component"),
})


def _current(sec: _Section):
    """[current]: v_c(0) = (north_m_s, east_m_s) and, for type "drift", "tidal" or "step",
    a time-varying model (sim.current). Returns (v_c(0), model or None)."""
    from sim.current import DriftingCurrent, StepCurrent, TidalCurrent

    kind = sec.string("type", "constant", CURRENT_TYPES)
    vc0 = (sec.number("north_m_s"), sec.number("east_m_s"))
    model = None
    try:
        if kind == "drift":
            model = DriftingCurrent(
                vc0[0], vc0[1],
                speed_rate_m_s2=sec.number("speed_rate_m_s_per_min", 0.0) / 60.0,
                rotation_rate_rad_s=math.radians(sec.number("rotation_rate_deg_per_min",
                                                            0.0)) / 60.0,
                gm_speed_std_m_s=sec.number("gauss_markov_speed_std_m_s", 0.0,
                                            non_negative=True),
                gm_direction_std_rad=math.radians(sec.number(
                    "gauss_markov_direction_std_deg", 0.0, non_negative=True)),
                gm_time_constant_s=sec.number("gauss_markov_time_constant_s", 300.0,
                                              positive=True),
                seed=sec.integer("seed", 1, minimum=0),
                duration_s=sec.number("gauss_markov_span_s", 7200.0, positive=True))
        elif kind == "tidal":
            model = TidalCurrent(
                vc0[0], vc0[1], period_s=sec.number("rotation_period_s", positive=True),
                speed_amplitude_m_s=sec.number("speed_amplitude_m_s", 0.0,
                                               non_negative=True))
        elif kind == "step":
            model = StepCurrent(
                vc0[0], vc0[1], step_time_s=sec.number("step_time_s", non_negative=True),
                step_north_m_s=sec.number("step_north_m_s", 0.0),
                step_east_m_s=sec.number("step_east_m_s", 0.0))
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None
    sec.finish()
    return vc0, model


describe("path", {
    "type": ("", "lemniscate_bernoulli, lemniscate_gerono, circle, line or waypoints"),
    "heading_offset_deg": ("deg", "rotation of the path"),
    "center_north_m": ("m", "centre, north (lemniscates, circle)"),
    "center_east_m": ("m", "centre, east (lemniscates, circle)"),
    "a_m": ("m", "lemniscates: the half-width"),
    "radius_m": ("m", "circle: radius"),
    "clockwise": ("", "circle: direction"),
    "start_north_m": ("m", "line: start, north"),
    "start_east_m": ("m", "line: start, east"),
    "course_deg": ("deg", "line: course"),
})


def _path(sec: _Section):
    kind = sec.string("type", choices=PATH_TYPES)
    off = math.radians(sec.number("heading_offset_deg", 0.0))
    cn, ce = sec.number("center_north_m", 0.0), sec.number("center_east_m", 0.0)
    if kind == "lemniscate_bernoulli":
        p = LemniscateBernoulli(sec.number("a_m", positive=True), cn, ce, off)
    elif kind == "lemniscate_gerono":
        p = LemniscateGerono(sec.number("a_m", positive=True), cn, ce, off)
    elif kind == "circle":
        p = Circle(sec.number("radius_m", positive=True), cn, ce,
                   sec.boolean("clockwise", True), off)
    else:
        p = StraightLine(sec.number("start_north_m", 0.0), sec.number("start_east_m", 0.0),
                         math.radians(sec.number("course_deg")), off)
    sec.finish()
    return p


def _gamma_range(path) -> tuple[float, float]:
    """One lap of a closed path (or ±1 km of a line), to search for the nearest point."""
    lap = period(path)
    if lap is None and hasattr(path, "waypoint_gamma"):  # an open waypoint path
        return (0.0, path.length)
    return (0.0, lap) if lap is not None else (-1000.0, 1000.0)


def speed_bound(speed) -> float:
    """sup over γ of |v_d(γ)| [m/s]."""
    if isinstance(speed, SinusoidalSpeed):
        return abs(speed.v0_m_s) + abs(speed.amplitude_m_s)
    return abs(speed.v0_m_s)


describe("speed", {
    "type": ("", "constant or sinusoid"),
    "v0_m_s": ("m/s", "the speed assignment v_d (sinusoid: its mean)"),
    "amplitude_m_s": ("m/s", "sinusoid: v_d = v0 + amplitude sin(k gamma)"),
    "k_rad_per_m": ("rad/m", "sinusoid: k"),
})


def _speed(sec: _Section):
    kind = sec.string("type", choices=SPEED_TYPES)
    if kind == "constant":
        s = ConstantSpeed(sec.number("v0_m_s"))
    else:
        s = SinusoidalSpeed(sec.number("v0_m_s"), sec.number("amplitude_m_s"),
                            sec.number("k_rad_per_m"))
    sec.finish()
    return s


describe("controller", {
    "K1": ("", "three positive gains of the kinematic step (15)"),
    "K2": ("", "three positive gains of the dynamic step (15)"),
    "lambda": ("", "the path-parameter law's gain lambda (21)"),
    "beta": ("", "the path-parameter law's gain beta (21)"),
    "Sigma1": ("", "two non-negative current-adaptation gains (24a)"),
    "Gamma": ("", "[controller.Gamma]: the damping-adaptation gain per uncertain term (24b)"),
    "vc_hat_max_m_s": ("m/s", "box projection of the current estimate"),
    "phi_hat_bounds": ("", "[controller.phi_hat_bounds]: term = [low, high] per uncertain term"),
    "gamma_dot_max_m_s": ("m/s", "bound on gamma-dot; must exceed sup |v_d|"),
    "gamma0_m": ("m", "initial gamma, or \"nearest\" (the path point nearest the start)"),
    "rate_hz": ("Hz", "control rate"),
    "type": ("", "the controller that runs (controller/registry.py; --controller)"),
    "form": ("", "\"projected\" (estimates and gamma-dot in their boxes) or \"published\" "
                 "(the paper's law, no projection)"),
    "current_observer_rad_s": ("rad/s", "pole of the current-and-rate observer "
                                        "(docs/varying-currents.md); 0 = the paper's (24a)"),
    "current_observer_reset_m": ("m", "the observer's position estimate is re-seated "
                                      "beyond this distance from the measurement"),
    "current_observer_start_rad_s": ("rad/s", "the observer's pole at the start, decaying "
                                              "as dp/dt = -p^2/decay to current_observer_rad_s "
                                              "(0 = no schedule)"),
    "current_observer_decay": ("", "kappa of the pole schedule (> 3 + sqrt 3)"),
    "underactuated": ("", "[controller.underactuated]: the gains of the law `under`"),
})
describe("controller.Gamma", {"*": ("", "damping-adaptation gain of this uncertain term")})
describe("controller.phi_hat_bounds", {"*": ("SI", "[low, high] of this term's estimate",
                                             "sign-keeping, 100 |phi_hat(0)| wide")})
describe("initial", {
    "x_m": ("m", "true initial north position"),
    "y_m": ("m", "true initial east position"),
    "psi_deg": ("deg", "true initial heading"),
    "u_m_s": ("m/s", "true initial surge velocity relative to the water"),
    "v_m_s": ("m/s", "true initial sway velocity relative to the water"),
    "r_deg_s": ("deg/s", "true initial yaw rate"),
    "estimates": ("", "[initial.estimates]: the controller's initial estimates"),
})
describe("initial.estimates", {
    "vc_hat_north_m_s": ("m/s", "initial current estimate, north"),
    "vc_hat_east_m_s": ("m/s", "initial current estimate, east"),
    "phi_hat": ("", "[initial.estimates.phi_hat]: initial estimate per uncertain term"),
})
describe("initial.estimates.phi_hat", {"*": ("SI", "initial estimate of this uncertain term")})
describe("simulation", {
    "plant_rate_hz": ("Hz", "plant integration rate (a multiple of controller.rate_hz)"),
    "duration_s": ("s", "simulated duration (--duration overrides it)"),
    "sample_period_s": ("s", "output row period (--sample-period overrides it)"),
})
describe("origin", {
    "lat_deg": ("deg", "latitude of the local NED frame's (0, 0), within +-89"),
    "lon_deg": ("deg", "longitude of the local NED frame's (0, 0)"),
})
describe("rc_override", {
    "surge_channel": ("", "RC channel (1-based) of surge"),
    "sway_channel": ("", "RC channel (1-based) of sway"),
    "yaw_channel": ("", "RC channel (1-based) of yaw"),
    "trim_us": ("us", "PWM at zero: PWM = trim + range tau/tau_max"),
    "range_us": ("us", "PWM from trim to full command"),
    "surge_steps": ("", "surge command in whole steps of range/steps (0 = continuous)"),
    "sway_steps": ("", "sway command in whole steps (0 = continuous)"),
    "yaw_steps": ("", "yaw command in whole steps (0 = continuous; docs/ardurover.md)"),
})
describe("controller.underactuated", {
    "k_p": ("1/s", "kinematic gain of (U2)"),
    "lookahead_m": ("m", "distance beyond which the correction's speed saturates at k_p Δ (U2)"),
    "k_s": ("1/s", "path-parameter gain of (U1)"),
    "sigma": ("1/s", "current-adaptation gains, north and east (U4)"),
    "omega_heading_rad_s": ("rad/s", "heading command filter ω_f (U6)"),
    "omega_surge_rad_s": ("rad/s", "surge command filter ω_u (U6)"),
    "k_u": ("1/s", "surge gain of (U7)"),
    "lam": ("1/s", "heading-error gain λ of (U7)"),
    "k_r": ("1/s", "yaw-rate gain of (U7)"),
    "u_min_m_s": ("m/s", "the least surge speed asked for (U5)"),
    "r_max_rad_s": ("rad/s", "the command filter's turn-rate limit (U6), below the hull's own",
                    "none"),
    "Gamma": ("", "[controller.underactuated.Gamma]: damping-adaptation gain per term (U8)"),
})
describe("controller.underactuated.Gamma", {"*": ("", "damping-adaptation gain of this term")})
def _under_gains(sec: _Section, unknown: tuple[str, ...]):
    """[controller.underactuated]: the gains of the underactuated law (controller/
    underactuated.py, docs/underactuated.md); every key optional. ``Gamma`` per uncertain
    term, all or none (none: the law's default_gamma)."""
    from controller.underactuated import UnderGains

    d = UnderGains()
    kw = {n: sec.number(n, getattr(d, n), positive=True)
          for n in ("k_p", "lookahead_m", "omega_heading_rad_s", "omega_surge_rad_s", "k_u",
                    "lam", "k_r", "u_min_m_s")}
    kw["k_s"] = sec.number("k_s", d.k_s, non_negative=True)
    if "r_max_rad_s" in sec.data:
        kw["r_max_rad_s"] = sec.number("r_max_rad_s", positive=True)
    kw["sigma"] = sec.numbers("sigma", 2, list(d.sigma), non_negative=True)
    gamma = ()
    if "Gamma" in sec.data:
        gtab = sec.table("Gamma")
        gamma = tuple(gtab.number(n, non_negative=True) for n in unknown)
        gtab.finish()
    sec.finish()
    try:
        return UnderGains(**kw, Gamma=gamma)
    except ValueError as exc:
        raise sec.fail(None, str(exc)) from None


def _gains(sec: _Section, unknown: tuple[str, ...]) -> Gains:
    K1 = sec.numbers("K1", 3, positive=True)
    K2 = sec.numbers("K2", 3, positive=True)
    lam = sec.number("lambda", positive=True)
    beta = sec.number("beta", positive=True)
    Sigma1 = sec.numbers("Sigma1", 2, non_negative=True)
    gtab = sec.table("Gamma", {})
    Gamma = tuple(gtab.number(n, non_negative=True) for n in unknown)
    extra = sorted(set(gtab.data) - set(unknown))
    if extra:
        raise gtab.fail(extra[0], "not an uncertain damping term of [vessel] "
                                  f"(uncertain: {', '.join(unknown) or 'none'})")
    return Gains(K1, K2, lam, beta, Sigma1, Gamma)
